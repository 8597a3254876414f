"""Procedural object geometry shared by every simulator backend."""

from .model import AssetModel, Collision, Joint, Link, Region, Visual
from .shapes import GENERATORS, build_asset, parameters_of
from .urdf import cache_dir, write_urdf

__all__ = [
    "AssetModel",
    "Collision",
    "Joint",
    "Link",
    "Region",
    "Visual",
    "GENERATORS",
    "build_asset",
    "parameters_of",
    "cache_dir",
    "write_urdf",
]
