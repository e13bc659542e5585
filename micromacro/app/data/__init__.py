"""Embedded inputs of the ``micromacro`` command (package data: ``demo.toml``)."""
