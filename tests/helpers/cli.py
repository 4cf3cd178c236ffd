"""``refgov`` in-process."""

from __future__ import annotations

from refgov.cli import main


def call(argv, capsys):
    """Run ``main(argv)``; return (exit code, stdout, stderr). argparse errors exit."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err
