"""Panel files shipped with the oracles (``default.toml``: the ten default users)."""
