"""The mutation check: the runner (:mod:`run`) and its catalogue (``catalogue.toml``)."""
