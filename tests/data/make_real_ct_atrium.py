"""Rebuild tests/data/real_ct_atrium.vtp, the project's own small real-anatomy fixture.

Provenance (see README.md beside this file): the real contrast cardiac CT crop
``cta_heart_crop.nii.gz`` of TotalSegmentator's test files (Apache-2.0), segmented by LAA
Studio's own shipped network (resources/models), meshed with ``mask_to_mesh`` and decimated
to ~4,000 triangles. The appendage tip (the tip of the network's appendage label) is written
to ``real_ct_atrium_apex.json``. No image data is kept, only this surface.

    PYTHONPATH=. .venv/bin/python tests/data/make_real_ct_atrium.py ../shared/data/ct/cta_heart_crop.nii.gz
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(ct_path) -> None:
    from laa_core.io.mesh import save_mesh
    from laa_core.io.scan import load_scan
    from laa_core.segmentation import segment
    from laa_core.surface import mask_to_mesh
    from laa_core.surface.meshing import apex_from_labels

    ct = load_scan(ct_path).image
    mask = segment(ct)
    mesh = mask_to_mesh(mask, target_faces=4000)
    apex = apex_from_labels(mask)
    save_mesh(mesh, HERE / "real_ct_atrium.vtp")
    (HERE / "real_ct_atrium_apex.json").write_text(json.dumps({
        "apex_mm": [round(float(v), 2) for v in apex], "n_verts": mesh.n_verts, "n_faces": mesh.n_faces,
        "source": "TotalSegmentator test file cta_heart_crop.nii.gz (Apache-2.0), LAA Studio network"}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1])
