import numpy as np
import pytest

from sinsd.nav import mounting


def test_alignment_string_maps_axes():
    C = mounting.parse("+X-Y-Z")
    assert np.array_equal(C @ [1, 2, 3], [1, -2, -3])
    C = mounting.parse("+Y+X-Z")
    assert np.array_equal(C @ [1, 2, 3], [2, 1, -3])
    assert np.isclose(np.linalg.det(C), 1.0)


@pytest.mark.parametrize(
    "text, words",
    [
        ("+X+Y-Z", "reflection"),
        ("+X+X+Z", "twice"),
        ("X+Y+Z", "axis alignment"),
        ("+X+Y", "axis alignment"),
    ],
)
def test_bad_alignment_strings(text, words):
    with pytest.raises(mounting.MountingError, match=words):
        mounting.parse(text)


def test_matrix_mounting_validated():
    c, s = np.cos(0.3), np.sin(0.3)
    C = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    assert np.allclose(mounting.parse(C), C)
    with pytest.raises(mounting.MountingError, match="orthonormal"):
        mounting.parse([[1, 0.1, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(mounting.MountingError, match="reflection"):
        mounting.parse([[1, 0, 0], [0, 1, 0], [0, 0, -1]])
    with pytest.raises(mounting.MountingError, match="3×3"):
        mounting.parse([[1, 0], [0, 1]])
    with pytest.raises(mounting.MountingError, match="numeric"):
        mounting.parse([["a", 0, 0], [0, 1, 0], [0, 0, 1]])


@pytest.mark.parametrize("text", ["+X+Y+Z", "+X-Y-Z", "+Y+X-Z", "-Z+X-Y"])
def test_an_axis_permutation_is_shown_as_its_string(text):
    C = mounting.parse(text)
    assert mounting.show(C) == text
    assert np.array_equal(mounting.parse(mounting.show(C)), C)


def test_any_other_mounting_is_shown_as_rows():
    c, s = np.cos(0.3), np.sin(0.3)
    C = mounting.parse([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    rows = mounting.show(C)
    assert isinstance(rows, list) and all(isinstance(x, float) for r in rows for x in r)
    assert np.array_equal(mounting.parse(rows), C)
