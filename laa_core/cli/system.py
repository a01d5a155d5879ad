"""``laa-studio self-check`` and ``laa-studio info``: is this installation healthy?

``self-check`` runs a short headless end-to-end check (it is what
``laa-studio --self-check`` of an installed or packaged app runs): load the
bundled synthetic LAA pair (``resources/selfcheck``), check the meshes,
re-mesh one (pymeshlab), write and read a NIfTI image (SimpleITK), compute one elastic distance with the fast ``test`` preset, render one picture
off screen, and write a one-page PDF. Each step prints OK/FAIL with its time;
the exit code is 0 when every step passed, 1 otherwise. Its files go to
``--out`` (default: ``selfcheck/`` in the user cache folder), never into the
install folder.
"""
from __future__ import annotations

import json
import sys
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

SELFCHECK_MESHES = ("laa_windsock.ply", "laa_chicken_wing.ply")


def register(subparsers) -> None:
    p = subparsers.add_parser("self-check", help="headless end-to-end check of this installation")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for the check's picture and PDF (default: selfcheck/ in the user cache folder)")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of lines")
    p.set_defaults(func=_self_check_cmd)

    i = subparsers.add_parser("info", help="versions, user folders and the log file")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=_info_cmd)


@dataclass
class Step:
    """One self-check step: ``ok``, ``seconds`` and a short ``detail`` (or the error)."""

    name: str
    ok: bool = False
    seconds: float = 0.0
    detail: str = ""
    data: dict = field(default_factory=dict)


class _Fail(Exception):
    """A self-check step failed with this message."""


def _step_environment(ctx):
    from laa_core import __version__
    from laa_core.system import setup_logging, user_dirs

    dirs = user_dirs()
    probe = dirs["cache"] / ".write-test"
    probe.write_text("ok")
    probe.unlink()
    log = setup_logging()
    import logging

    logging.getLogger("laa_core.selfcheck").info("self-check started (laa-studio %s)", __version__)
    ctx["out"].mkdir(parents=True, exist_ok=True)
    return f"laa-studio {__version__}, Python {sys.version.split()[0]}, log {log}", {"log": str(log)}


def _step_load(ctx):
    from laa_core.io.mesh import load_mesh
    from laa_core.io.mesh_check import check_mesh
    from laa_core.system import resource_path

    meshes = []
    for name in SELFCHECK_MESHES:
        mesh, rep = check_mesh(load_mesh(resource_path("selfcheck", name)), repair=False, name=name)
        if not rep.ok or rep.n_boundary_loops != 1:
            raise _Fail(f"{name}: unexpected mesh check result {rep.problems}, "
                        f"{rep.n_boundary_loops} boundary loops")
        meshes.append(mesh)
    ctx["meshes"] = meshes
    return ", ".join(f"{n} ({m.n_verts} vertices)" for n, m in zip(SELFCHECK_MESHES, meshes)), {}


def _step_distance(ctx):
    if "meshes" not in ctx:
        raise _Fail("skipped: the meshes did not load")
    from laa_core.elastic import match

    a, b = ctx["meshes"]
    res = match(a, b, preset="test")
    d = float(res.distance)
    if not (d == d and 0.0 < d < 1e6):
        raise _Fail(f"the elastic distance is not a positive finite number ({d})")
    ctx["distance"] = d
    return f"H2 distance {d:.3f} ({res.iterations} iterations, device {res.device})", \
        {"distance": d, "iterations": int(res.iterations)}


def _step_remesh(ctx):
    if "meshes" not in ctx:
        raise _Fail("skipped: the meshes did not load")
    from laa_core.io.mesh_check import boundary_loops, resample_mesh

    out = resample_mesh(ctx["meshes"][0], 150)   # pymeshlab and its filter plugins
    if not 120 <= out.n_verts <= 180 or len(boundary_loops(out)) != 1:
        raise _Fail(f"re-meshing gave {out.n_verts} vertices and {len(boundary_loops(out))} boundary loops "
                    "(wanted about 150 and 1): pymeshlab's plugins may be missing")
    return f"pymeshlab isotropic re-mesh to {out.n_verts} vertices", {"n_verts": out.n_verts}


def _step_image_io(ctx):
    import numpy as np
    import SimpleITK as sitk

    arr = (np.arange(16 ** 3, dtype=np.int16).reshape(16, 16, 16) % 700) - 200
    img = sitk.GetImageFromArray(arr)
    img.SetSpacing((0.7, 0.7, 1.25))
    path = ctx["out"] / "selfcheck_image.nii.gz"
    sitk.WriteImage(img, str(path))
    back = sitk.ReadImage(str(path))
    if not np.array_equal(sitk.GetArrayFromImage(back), arr) or \
            not np.allclose(back.GetSpacing(), (0.7, 0.7, 1.25)):
        raise _Fail("a NIfTI image did not read back identically")
    path.unlink()
    return f"SimpleITK {sitk.Version_VersionString()} NIfTI write/read", {}


def _step_render(ctx):
    if "meshes" not in ctx:
        raise _Fail("skipped: the meshes did not load")
    from laa_core.render import image_variance, render_mesh

    img = render_mesh(ctx["meshes"][0], view="front", size=(320, 320))
    var = image_variance(img)
    if var < 50.0:
        raise _Fail(f"the off-screen picture is blank (pixel variance {var:.1f})")
    import imageio.v3 as iio

    png = ctx["out"] / "selfcheck_render.png"
    iio.imwrite(png, img)
    ctx["png"] = png
    return f"{img.shape[1]}x{img.shape[0]} px, pixel variance {var:.0f}, {png}", {"png": str(png)}


def _step_pdf(ctx):
    from reportlab.lib.pagesizes import A4
    from reportlab.lib.units import mm
    from reportlab.pdfgen import canvas

    from laa_core import __version__

    pdf = ctx["out"] / "selfcheck_report.pdf"
    c = canvas.Canvas(str(pdf), pagesize=A4)
    w, h = A4
    c.setFont("Helvetica-Bold", 16)
    c.drawString(20 * mm, h - 25 * mm, "LAA Studio self-check")
    c.setFont("Helvetica", 10)
    c.drawString(20 * mm, h - 33 * mm, f"laa-studio {__version__}, {time.strftime('%Y-%m-%d %H:%M:%S')}")
    y = h - 45 * mm
    for st in ctx["steps"]:
        c.drawString(20 * mm, y, f"{'OK  ' if st.ok else 'FAIL'}  {st.name:<18s} {st.seconds:6.2f} s  {st.detail[:70]}")
        y -= 6 * mm
    if "distance" in ctx:
        c.drawString(20 * mm, y - 4 * mm, f"Elastic distance windsock - chicken wing (test preset): {ctx['distance']:.3f}")
    if "png" in ctx:
        c.drawImage(str(ctx["png"]), 20 * mm, y - 100 * mm, width=80 * mm, height=80 * mm)
    c.showPage()
    c.save()
    data = pdf.read_bytes()
    if not data.startswith(b"%PDF") or len(data) < 1000:
        raise _Fail(f"the PDF {pdf} is not valid")
    return f"{len(data) // 1024} kB, {pdf}", {"pdf": str(pdf)}


STEPS = (("environment", _step_environment), ("load meshes", _step_load), ("re-mesh", _step_remesh),
         ("image I/O", _step_image_io), ("elastic distance", _step_distance), ("render picture", _step_render),
         ("write PDF", _step_pdf))


def run_self_check(out=None, echo=print) -> list[Step]:
    """Run every step (a failure does not stop the others); returns the :class:`Step` list.

    ``out``: folder for the picture and PDF (default ``selfcheck/`` in the user
    cache folder). ``echo``: called with one line per step (None: silent).
    """
    from laa_core.render import ensure_offscreen

    ensure_offscreen()
    if out is None:
        from laa_core.system import user_dir

        out = user_dir("cache") / "selfcheck"
    ctx = {"out": Path(out), "steps": []}
    for name, fn in STEPS:
        st = Step(name)
        t0 = time.perf_counter()
        try:
            st.detail, st.data = fn(ctx)
            st.ok = True
        except _Fail as exc:
            st.detail = str(exc)
        except Exception as exc:  # noqa: BLE001 - every failure is reported, none stops the check
            # An ImportError here is a broken installation: a library it needs is missing.
            st.detail = (f"not available in this installation ({exc})" if isinstance(exc, ImportError)
                         else f"{type(exc).__name__}: {exc}")
            import logging

            logging.getLogger("laa_core.selfcheck").error("self-check step %s failed:\n%s", name,
                                                          traceback.format_exc())
        st.seconds = time.perf_counter() - t0
        ctx["steps"].append(st)
        if echo:
            echo(f"{'OK  ' if st.ok else 'FAIL'}  {name:<17s} {st.seconds:7.2f} s  {st.detail}")
    return ctx["steps"]


def _self_check_cmd(args) -> int:
    t0 = time.perf_counter()
    steps = run_self_check(args.out, echo=None if args.json else print)
    n_bad = sum(not s.ok for s in steps)
    total = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"ok": n_bad == 0, "seconds": total, "steps": [asdict(s) for s in steps]}, indent=1))
    elif n_bad:
        print(f"self-check FAILED: {n_bad} of {len(steps)} steps failed ({total:.1f} s); "
              "details in the log file (laa-studio info)")
    else:
        print(f"self-check passed: {len(steps)} steps in {total:.1f} s")
    return 1 if n_bad else 0


def _info_cmd(args) -> int:
    from laa_core.system import install_root, log_path, user_dirs, versions

    info = {"versions": versions(), "install_root": str(install_root()),
            "user_dirs": {k: str(v) for k, v in user_dirs().items()}, "log_file": str(log_path())}
    if args.json:
        print(json.dumps(info, indent=1))
        return 0
    for k, v in info["versions"].items():
        print(f"{k:<20s} {v}")
    print(f"{'install folder':<20s} {info['install_root']}")
    for k, v in info["user_dirs"].items():
        print(f"{k + ' folder':<20s} {v}")
    print(f"{'log file':<20s} {info['log_file']}")
    return 0
