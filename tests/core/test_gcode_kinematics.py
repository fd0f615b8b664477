"""Cartesian kinematics: identity axes, the build volume and the header description."""

from __future__ import annotations

import numpy as np
import pytest

from pentaslice.kinematics import Cartesian, kinematics_for
from pentaslice_contracts.errors import MeshError
from pentaslice_contracts.profiles import PrinterProfile


def test_profile_gives_cartesian_with_its_volume() -> None:
    kin = kinematics_for(PrinterProfile(name="t", bed_x_mm=200, bed_y_mm=180, height_mm=150))
    assert kin == Cartesian(200, 180, 150)
    assert kin.describe() == {"type": "xyz"} and kin.axis_letters == ("X", "Y", "Z")


def test_machine_axes_are_the_part_coordinates() -> None:
    kin = Cartesian(200, 200, 200)
    points = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    assert np.array_equal(kin.to_machine(points, np.array([0.0, 0.0, 1.0])), points)
    with pytest.raises(MeshError, match="tilts the tool"):
        kin.to_machine(points, np.array([[0, 0, 1.0], [0, 1.0, 0]]))


@pytest.mark.parametrize(
    ("point", "message"),
    [((-0.5, 10, 1), "X reaches -0.50 mm"), ((10, 180.2, 1), "Y reaches 180.20 mm"), ((10, 10, 151), "Z reaches 151")],
)
def test_leaving_the_volume_names_the_axis_and_the_overrun(point: tuple[float, float, float], message: str) -> None:
    kin = Cartesian(200, 180, 150)
    inside = np.array([[0.0, 0.0, 0.0], [200.0, 180.0, 150.0]])
    kin.check_limits(inside)
    kin.check_limits(np.zeros((0, 3)))
    with pytest.raises(MeshError, match=message):
        kin.check_limits(np.vstack([inside, point]))
