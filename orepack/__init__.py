"""orepack: an autonomous ore-packing lab (library part; no web imports)."""

__version__ = "0.1.0"
