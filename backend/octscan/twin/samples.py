"""PNG samples of the twin's images for people to judge (``octscan twin samples --out DIR``).

The endoscope view of the default scene, clean and with glints, occlusion and noise, and
B-scans in the three contact states (Section VI-B), polar and Cartesian.
"""

from __future__ import annotations

from pathlib import Path


def write_twin_samples(out_dir: Path) -> list[Path]:
    """Write the samples; returns their paths."""
    from octscan.twin import endoscope_render, oct_bscan

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = list(endoscope_render.write_samples(out_dir))
    paths += list(oct_bscan.write_samples(out_dir))
    return paths
