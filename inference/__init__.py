"""Shipped inference recipes (TOML data, installed as ``purkinfer._recipes``; read them through
:mod:`purkinfer.resources`)."""
