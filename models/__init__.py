"""Shipped model definitions (TOML data, installed as ``purkinfer._models``; read them through
:mod:`purkinfer.resources`)."""
