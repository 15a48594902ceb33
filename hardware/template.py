"""A printable 1:1 fiber template: where to stick each fiber, with its number and length in mm.

Both faces are drawn as the person applying the fibers sees them: the top face from above, and the
bottom face from below (the sheet turned over about its y axis, so x runs the other way). The 20 marker
dots are drawn on the top face, and a 10 mm scale bar checks the print scale.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from sim import FiberPattern, SheetSpec
from sim.grid import clip_to_disc, fiber_extent, marker_centres_m  # noqa: F401 (clip_to_disc lived here)

GAP_MM = 20.0
MARGIN_MM = 15.0


@dataclass
class Segment:
    face: str
    number: int
    start_mm: np.ndarray  # (2,) on the drawn face, origin at the disc centre, y up
    end_mm: np.ndarray

    @property
    def length_mm(self) -> float:
        return float(np.linalg.norm(self.end_mm - self.start_mm))


def segments(pattern: FiberPattern, spec: SheetSpec) -> tuple[list[Segment], list[str]]:
    """Fibers in mm, clipped to the disc (``sim.grid.fiber_extent``); and the fibers that miss it."""
    n, size_mm = spec.diameter_voxels, spec.voxel_size_m * 1e3
    c = (n - 1) / 2.0
    out, missing = [], []
    for face in ("top", "bottom"):
        for k, fiber in enumerate(getattr(pattern, face), start=1):
            extent = fiber_extent(fiber, n)
            if extent is None:
                missing.append(f"{face} fiber {k}")
                continue
            p, q = ((end - c) * size_mm for end in extent)
            if face == "bottom":  # seen from below
                p[0], q[0] = -p[0], -q[0]
            out.append(Segment(face, k, p, q))
    return out, missing


def write_svg(path, pattern: FiberPattern, spec: SheetSpec = SheetSpec()) -> list[Segment]:
    segs, missing = segments(pattern, spec)
    radius = spec.diameter_voxels * spec.voxel_size_m * 1e3 / 2.0
    width = 2 * MARGIN_MM + 4 * radius + GAP_MM
    height = 2 * MARGIN_MM + 2 * radius + 25.0
    centres = {"top": (MARGIN_MM + radius, MARGIN_MM + 10 + radius),
               "bottom": (MARGIN_MM + 3 * radius + GAP_MM, MARGIN_MM + 10 + radius)}
    colours = {"top": "#000000", "bottom": "#c0007a"}
    el = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.2f}mm" height="{height:.2f}mm" '
          f'viewBox="0 0 {width:.2f} {height:.2f}">',
          '<style>text{font-family:sans-serif}</style>']
    for face, (cx, cy) in centres.items():
        title = "TOP face (seen from above)" if face == "top" else "BOTTOM face (sheet turned over)"
        el.append(f'<text x="{cx:.2f}" y="{MARGIN_MM:.2f}" font-size="5" text-anchor="middle">{title}</text>')
        el.append(f'<circle class="disc" data-face="{face}" cx="{cx:.3f}" cy="{cy:.3f}" r="{radius:.3f}" '
                  'fill="none" stroke="#888" stroke-width="0.3"/>')
        el.append(f'<line x1="{cx - 3:.2f}" y1="{cy:.2f}" x2="{cx + 3:.2f}" y2="{cy:.2f}" '
                  'stroke="#888" stroke-width="0.2"/>')
        el.append(f'<line x1="{cx:.2f}" y1="{cy - 3:.2f}" x2="{cx:.2f}" y2="{cy + 3:.2f}" '
                  'stroke="#888" stroke-width="0.2"/>')
    cx, cy = centres["top"]
    for j, (mx, my) in enumerate(marker_centres_m(spec.diameter_voxels, spec.voxel_size_m) * 1e3):
        el.append(f'<circle class="marker" data-marker="{j}" cx="{cx + mx:.3f}" cy="{cy - my:.3f}" r="2" '
                  'fill="#2a2" fill-opacity="0.5"/>')
    for s in segs:
        cx, cy = centres[s.face]
        (x0, y0), (x1, y1) = s.start_mm, s.end_mm
        el.append(f'<line class="fiber" data-face="{s.face}" data-number="{s.number}" '
                  f'data-length-mm="{s.length_mm:.1f}" x1="{cx + x0:.3f}" y1="{cy - y0:.3f}" x2="{cx + x1:.3f}" '
                  f'y2="{cy - y1:.3f}" stroke="{colours[s.face]}" stroke-width="1.2" stroke-linecap="round"/>')
        mx, my = (x0 + x1) / 2, (y0 + y1) / 2
        el.append(f'<text x="{cx + mx + 1.5:.2f}" y="{cy - my - 1.5:.2f}" font-size="3.5" fill="{colours[s.face]}">'
                  f'{s.number}: {s.length_mm:.1f} mm</text>')
    bar_y = height - MARGIN_MM
    el.append(f'<line class="scale-bar" x1="{MARGIN_MM:.2f}" y1="{bar_y:.2f}" x2="{MARGIN_MM + 10:.2f}" '
              f'y2="{bar_y:.2f}" stroke="#000" stroke-width="0.8"/>')
    el.append(f'<text x="{MARGIN_MM + 12:.2f}" y="{bar_y + 1.5:.2f}" font-size="4">10 mm (check the print scale; '
              f'disc {2 * radius:.0f} mm across)</text>')
    if missing:
        el.append(f'<text x="{width / 2:.2f}" y="{bar_y + 1.5:.2f}" font-size="3.5">not on the sheet, skip: '
                  f'{escape(", ".join(missing))}</text>')
    el.append("</svg>")
    Path(path).write_text("\n".join(el) + "\n")
    return segs


def write_pdf(path, pattern: FiberPattern, spec: SheetSpec = SheetSpec()):
    """The same drawing at 1:1 through matplotlib (a figure sized in inches from millimetres)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    segs, missing = segments(pattern, spec)
    radius = spec.diameter_voxels * spec.voxel_size_m * 1e3 / 2.0
    width, height = 2 * MARGIN_MM + 4 * radius + GAP_MM, 2 * MARGIN_MM + 2 * radius + 25.0
    fig = plt.figure(figsize=(width / 25.4, height / 25.4))
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_xlim(0, width)
    ax.set_ylim(0, height)
    ax.set_aspect("equal")
    ax.axis("off")
    centres = {"top": (MARGIN_MM + radius, MARGIN_MM + 15 + radius),
               "bottom": (MARGIN_MM + 3 * radius + GAP_MM, MARGIN_MM + 15 + radius)}
    for face, (cx, cy) in centres.items():
        ax.add_patch(plt.Circle((cx, cy), radius, fill=False, color="grey", lw=0.8))
        ax.text(cx, cy + radius + 5, "TOP face (from above)" if face == "top" else "BOTTOM face (turned over)",
                ha="center", fontsize=9)
    for mx, my in marker_centres_m(spec.diameter_voxels, spec.voxel_size_m) * 1e3:
        ax.add_patch(plt.Circle((centres["top"][0] + mx, centres["top"][1] + my), 2, color="green", alpha=0.5))
    for s in segs:
        cx, cy = centres[s.face]
        (x0, y0), (x1, y1) = s.start_mm, s.end_mm
        ax.plot([cx + x0, cx + x1], [cy + y0, cy + y1], color="black" if s.face == "top" else "#c0007a", lw=3)
        ax.text(cx + (x0 + x1) / 2 + 1.5, cy + (y0 + y1) / 2 + 1.5, f"{s.number}: {s.length_mm:.1f} mm", fontsize=7)
    ax.plot([MARGIN_MM, MARGIN_MM + 10], [MARGIN_MM, MARGIN_MM], color="black", lw=2)
    # As on the SVG: a printer's "fit to page" would silently scale the template.
    ax.text(MARGIN_MM + 12, MARGIN_MM - 1, f"10 mm (check the print scale; disc {2 * radius:.0f} mm across)",
            fontsize=8)
    if missing:
        ax.text(width / 2, MARGIN_MM - 1, f"not on the sheet, skip: {', '.join(missing)}", fontsize=7)
    fig.savefig(path)
    plt.close(fig)
