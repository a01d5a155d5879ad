"""The GUI tests' render checks must fail on a view that draws nothing or the wrong thing."""
from __future__ import annotations

import pytest

from tests.app.gui_helpers import assert_view_renders, hue_fraction

pytestmark = pytest.mark.gui


@pytest.fixture
def viewer(qtbot):
    from app.views.viewer3d import Viewer3D

    v = Viewer3D()
    v.resize(320, 240)
    qtbot.addWidget(v)
    v.show()
    qtbot.waitExposed(v)
    yield v
    v.close_viewer()


def test_a_caption_without_a_mesh_is_not_a_render(viewer):
    viewer.plotter.add_text("Cohort map: a caption and nothing else", font_size=12, color="black")
    viewer.plotter.add_axes()
    with pytest.raises(AssertionError, match="no visible 3-D object|draws nothing"):
        assert_view_renders(viewer, "caption only")


def test_a_mesh_is_found_in_its_colour_and_a_wrong_colour_fails(viewer):
    import pyvista as pv

    actor = viewer.add_mesh(pv.Sphere(radius=10.0), color="#59a14f")
    hidden = viewer.add_mesh(pv.Cube(center=(30, 0, 0)), color="#e15759")
    hidden.VisibilityOff()
    viewer.plotter.reset_camera(bounds=(-12, 12, -12, 12, -12, 12))
    img = assert_view_renders(viewer, "sphere", {"sphere": (actor, "#59a14f")})
    assert hue_fraction(img, "#59a14f") > 0.05 and hue_fraction(img, "#e15759") == 0.0
    with pytest.raises(AssertionError, match="colour"):
        assert_view_renders(viewer, "sphere", {"sphere": (actor, "#4e79a7")})
    with pytest.raises(AssertionError, match="not shown"):
        assert_view_renders(viewer, "sphere", {"cube": (hidden, None)})
    actor.GetProperty().SetOpacity(0.0)          # present in the scene but invisible
    with pytest.raises(AssertionError, match="draws"):
        assert_view_renders(viewer, "transparent sphere")
