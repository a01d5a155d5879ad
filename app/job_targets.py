"""Functions that ProcessJob runs in a worker process (importable, picklable, Qt-free).

Each opens its own ``Project`` on the folder, does the work with the core,
stores the result and returns a small summary dict. ``cancel`` is the job's
``app.cancel_gate.CancelGate``: a target passes its point of no return (``may_store``)
just before it writes, so that a cancelled job has stored nothing.
"""
from __future__ import annotations

from app.cancel_gate import may_store


def segment_patient(project_dir: str, pid: str, device: str = "cpu", weights: str | None = None,
                    progress=None, cancel=None) -> dict:
    """Run the CNN on patient ``pid``'s scan and store the mask as kind ``model``.

    A mask that holds no atrium (under ``pipeline.MIN_ATRIUM_ML``, the bound ``import-ct`` applies:
    :func:`laa_core.pipeline.check_cnn_labels`) raises ``PipelineError`` before anything is stored.

    ``weights``: a weights file (default: the installed network, ``segmentation.weights_path``).
    """
    import numpy as np
    import SimpleITK as sitk

    from laa_core.cohort.store import Project
    from laa_core.io.scan import hu_warnings
    from laa_core.pipeline import check_cnn_labels
    from laa_core.segmentation import segment

    project = Project.open(project_dir)
    try:
        scan = project.get_scan(pid)
        if scan is None:
            raise ValueError(f"patient {pid} has no CT scan: import one first (File > Import CT…).")
        step = None
        if progress:
            progress(0.02, "loading the network")

            def step(fraction, message):  # after the 2 % above: the bar never goes back to 0 %
                progress(0.02 + 0.98 * float(fraction), message)
        mask = segment(scan, device=device, weights=weights, progress=step, cancel=cancel)
        check_cnn_labels(mask, f"patient {pid}'s scan", hu_warnings(scan))
        if not may_store(cancel):
            return {"cancelled": True}
        project.set_mask(pid, "model", mask)
        arr = sitk.GetArrayViewFromImage(mask)
        vox = float(np.prod(mask.GetSpacing())) / 1000.0
        return {"patient": pid, "atrium_ml": float((arr == 1).sum() * vox),
                "laa_ml": float((arr == 2).sum() * vox)}
    finally:
        project.close()


def self_test(steps: int = 5, delay_s: float = 0.1, fail: bool = False, commit_at: int = -1,
              progress=None, cancel=None) -> dict:
    """A tiny job (sleeps ``steps`` × ``delay_s``) that checks the worker-process plumbing.

    ``commit_at``: at that step it passes its point of no return (as a target does before
    storing): a cancel after it is refused and the job runs to its end.
    """
    import os
    import time

    for k in range(int(steps)):
        stop = not may_store(cancel) if k == commit_at else (cancel is not None and cancel())
        if stop:  # after the commit a cancel is refused: cancel() stays False
            return {"cancelled_at": k}
        time.sleep(float(delay_s))
        if progress:
            progress((k + 1) / steps, f"step {k + 1}/{steps}")
    if fail:
        raise ValueError("the self-test job was asked to fail")
    return {"steps": int(steps), "pid": os.getpid()}


def train_segmenter(out: str, max_minutes: float = 30.0, progress=None, cancel=None) -> dict:
    """Train the segmentation network on synthetic phantoms into ``out`` (a user folder)."""
    from laa_core.segmentation.training import train

    summary = train(out=out, max_minutes=float(max_minutes), progress=progress, cancel=cancel)
    keep = {k: v for k, v in (summary or {}).items() if isinstance(v, (int, float, str, bool))}
    keep["weights"] = str(out)
    return keep
