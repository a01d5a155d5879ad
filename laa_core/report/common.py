"""Shared pieces of the PDF reports: number formats, styles, page template, image flowables.

Number formats (stated in every report): analysis scores, distances and MDS
coordinates with 3 decimals (``f"{x:.3f}"``, exactly the JSON value rounded);
lengths (mm) and areas (mm²) with 1 decimal; volumes (mL) with 2 decimals.
"""
from __future__ import annotations

import io

import numpy as np

from laa_core.analysis.errors import MissingStepError
from laa_core.measurements import MEASUREMENTS  # noqa: F401 - re-exported; defined once in laa_core.measurements

FORMAT_NOTE = ("Numbers: scores, distances and MDS coordinates with 3 decimals; lengths (mm) and "
               "areas (mm²) with 1 decimal; volumes (mL) with 2 decimals.")
#: What the elastic distance is (it has no unit): printed wherever a report gives distances.
DISTANCE_NOTE = ("The elastic distance has no physical unit: it is the square root of the energy of the "
                 "optimal deformation path between the two surfaces (second-order elastic metric), a weighted "
                 "sum of terms in different powers of mm. Compare distances only within one elastic preset and "
                 "distance key, never across presets or with other studies.")
RESEARCH_NOTE = ("Research tool, not a diagnosis. LAA Studio computes shape statistics for research; "
                 "its output must not be used on its own to make clinical decisions.")


class ReportError(MissingStepError):
    """A report that cannot be built (a missing step, an unknown patient): says what to run."""


def f3(x) -> str:
    """3 decimals, or 'n/a' for None/NaN."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{float(x):.3f}"


def fmt_meas(x, decimals: int) -> str:
    if x is None:
        return "not measured"
    return f"{float(x):.{decimals}f}"


def interval(s: dict) -> str:
    """'median (lo to hi); mean m' of a {median, lo, hi, mean} summary over runs, 3 decimals.

    The central value is the median, which always lies inside the 2.5–97.5 percentile interval;
    the mean is printed beside it (a few outlying runs can pull the mean outside the interval,
    e.g. 98 runs at 0.598 and 2 at 0.4). A summary without a median (older runs) prints the
    mean first when it lies inside the interval, else 'mean m; 95% of runs lo to hi'.
    """
    if not s or s.get("mean") is None:
        return "n/a"
    if s.get("median") is not None:
        return f"{f3(s['median'])} ({f3(s['lo'])} to {f3(s['hi'])}); mean {f3(s['mean'])}"
    if s["lo"] - 1e-12 <= s["mean"] <= s["hi"] + 1e-12:
        return f"{f3(s['mean'])} ({f3(s['lo'])} to {f3(s['hi'])})"
    return f"mean {f3(s['mean'])}; 95% of runs {f3(s['lo'])} to {f3(s['hi'])}"


def styles():
    from reportlab.lib.styles import ParagraphStyle, getSampleStyleSheet

    ss = getSampleStyleSheet()
    base = ss["BodyText"]
    return {
        "title": ParagraphStyle("t", parent=ss["Title"], fontSize=20, leading=24, spaceAfter=10),
        "h1": ParagraphStyle("h1", parent=ss["Heading1"], fontSize=15, leading=18, spaceBefore=6, spaceAfter=6),
        "h2": ParagraphStyle("h2", parent=ss["Heading2"], fontSize=12, leading=15, spaceBefore=6, spaceAfter=4),
        "body": ParagraphStyle("b", parent=base, fontSize=9.5, leading=12.5),
        "small": ParagraphStyle("s", parent=base, fontSize=8, leading=10, textColor="#444444"),
        "cell": ParagraphStyle("c", parent=base, fontSize=8.5, leading=10.5),
        "note": ParagraphStyle("n", parent=base, fontSize=10, leading=13, textColor="#8B0000",
                               borderColor="#8B0000", borderWidth=1, borderPadding=6, spaceBefore=8,
                               spaceAfter=8, backColor="#FFF3F3"),
    }


def esc(text) -> str:
    """Escape text for a reportlab Paragraph."""
    return (str(text).replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))


def table(rows, col_widths=None, header=True, font_size=8.5):
    """A plain grid table; ``rows`` of str (or flowables)."""
    from reportlab.lib import colors
    from reportlab.platypus import Table, TableStyle

    t = Table(rows, colWidths=col_widths, repeatRows=1 if header else 0, hAlign="LEFT")
    style = [
        ("FONT", (0, 0), (-1, -1), "Helvetica", font_size),
        ("GRID", (0, 0), (-1, -1), 0.4, colors.HexColor("#999999")),
        ("VALIGN", (0, 0), (-1, -1), "MIDDLE"),
        ("TOPPADDING", (0, 0), (-1, -1), 2), ("BOTTOMPADDING", (0, 0), (-1, -1), 2),
    ]
    if header:
        style += [("FONT", (0, 0), (-1, 0), "Helvetica-Bold", font_size),
                  ("BACKGROUND", (0, 0), (-1, 0), colors.HexColor("#E8EEF4"))]
    t.setStyle(TableStyle(style))
    return t


def png_image(png: bytes, width_pt: float):
    """A reportlab Image flowable of PNG bytes scaled to ``width_pt`` (aspect kept)."""
    from PIL import Image as PILImage
    from reportlab.platypus import Image

    with PILImage.open(io.BytesIO(png)) as im:
        w, h = im.size
    return Image(io.BytesIO(png), width=width_pt, height=width_pt * h / w)


def array_image(img: np.ndarray, width_pt: float):
    """A reportlab Image flowable of an (h, w, 3) uint8 array."""
    from PIL import Image as PILImage

    buf = io.BytesIO()
    PILImage.fromarray(np.asarray(img, dtype=np.uint8)).save(buf, format="PNG")
    return png_image(buf.getvalue(), width_pt)


def make_doc(out, title: str, footer: str):
    """A reproducible (``invariant=1``) A4 document with a footer line and page numbers."""
    from reportlab.lib.pagesizes import A4
    from reportlab.lib.units import mm
    from reportlab.platypus import SimpleDocTemplate

    def on_page(canvas, doc):
        canvas.saveState()
        canvas.setFont("Helvetica", 7.5)
        canvas.setFillColorRGB(0.35, 0.35, 0.35)
        canvas.drawString(15 * mm, 10 * mm, footer)
        canvas.drawRightString(A4[0] - 15 * mm, 10 * mm, f"page {doc.page}")
        canvas.restoreState()

    doc = SimpleDocTemplate(str(out), pagesize=A4, leftMargin=15 * mm, rightMargin=15 * mm,
                            topMargin=15 * mm, bottomMargin=18 * mm, title=title,
                            author="LAA Studio", creator="LAA Studio", producer="LAA Studio",
                            subject=title, invariant=1)
    return doc, on_page


def flatten_params(params: dict, prefix: str = "") -> list[tuple[str, str]]:
    """``[(dotted key, value as text)]`` of a nested params dict (short values only)."""
    out = []
    for k in sorted(params):
        v = params[k]
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += flatten_params(v, key + ".")
        elif isinstance(v, (list, tuple)) and v and all(isinstance(x, dict) for x in v):
            for j, x in enumerate(v):
                out += flatten_params(x, f"{key}.{j + 1}.")
        elif isinstance(v, (list, tuple)):
            if len(v) <= 8 and all(isinstance(x, (int, float, str, bool)) or x is None for x in v):
                out.append((key, ", ".join(_short(x) for x in v)))
            else:
                out.append((key, f"[{len(v)} values]"))
        else:
            out.append((key, _short(v)))
    return out


#: Top-level keys of a pair result's ``params`` that describe the run (the rest, e.g. the
#: rotation found or per-stage energies, belong to one pair and are not shown).
RUN_PARAM_KEYS = ("preset_key", "dtype", "seed", "align", "device")


def display_params(params: dict) -> list[tuple[str, str]]:
    """The metric coefficients and matching parameters of a stored pair result, flattened.

    With the elastic engine's layout (``params["preset"]`` a dict) only the preset and
    :data:`RUN_PARAM_KEYS` are shown; any other dict is shown whole.
    """
    if isinstance(params.get("preset"), dict):
        out = flatten_params(params["preset"])
        return out + [(k, _short(params[k])) for k in RUN_PARAM_KEYS if k in params]
    return flatten_params(params)


def _short(x) -> str:
    if isinstance(x, float):
        return f"{x:g}"
    return str(x)
