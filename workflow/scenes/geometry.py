"""Geometry scene: the solidification module alone (grains, channels, widths) and its outputs."""
from __future__ import annotations


def run(ctx) -> dict:
    return {}
