"""The professional BVH takes in ../shared/data/bvh: load, match an independent FK, round-trip."""

from __future__ import annotations

import numpy as np
import pytest
from bvh_reference import reference_fk, reference_read
from conftest import shared_bvh_files

from mocap.io.bvh import format_bvh, parse_bvh, read_bvh

FILES = shared_bvh_files()
pytestmark = pytest.mark.skipif(not FILES, reason="../shared/data/bvh is absent")


@pytest.fixture(scope="module", params=FILES, ids=[f.name for f in FILES])
def take(request):
    path = request.param
    text = path.read_text()
    return path, text, reference_read(text)


def test_loads_and_matches_independent_fk(take):
    path, _, (names, parents, offsets, channels, ft, values) = take
    m = read_bvh(path, to_units="cm", to_up="y")
    assert m.skeleton.names == tuple(names)
    assert m.n_frames == values.shape[0]
    assert m.frame_time == ft == 0.0333333
    assert m.skeleton.n_joints == 22 and m.skeleton.n_channels == 132
    ref_pos, _ = reference_fk(names, parents, offsets, channels, values)
    np.testing.assert_allclose(m.world_positions(), ref_pos, rtol=0, atol=1e-6)


def test_library_frame_is_metres_z_up(take):
    path, _, ref = take
    m_file = read_bvh(path, to_units="cm", to_up="y")
    m = read_bvh(path)
    p = m_file.world_positions() / 100.0
    np.testing.assert_allclose(m.world_positions(), np.stack([p[..., 0], -p[..., 2], p[..., 1]], -1),
                               atol=1e-12)
    height = m.world_positions()[..., 2]
    assert 1.2 < height.max() < 2.2  # an adult actor, in metres, standing on the Z axis


def test_round_trip_channels_and_positions(take):
    path, text, (names, parents, offsets, channels, ft, values) = take
    out = format_bvh(read_bvh(path)).decode()
    names2, parents2, offsets2, channels2, ft2, values2 = reference_read(out)
    assert names2 == names and parents2 == parents and channels2 == channels and ft2 == ft
    np.testing.assert_allclose(offsets2, offsets, atol=1e-9)
    # Every channel equal apart from whole turns that continuity adds where the input wrapped around.
    d = values2 - values
    turns = np.round(d / 360.0)
    np.testing.assert_allclose(d - 360.0 * turns, 0.0, atol=1e-6)
    rot_cols = np.array([c.endswith("rotation") for ch in channels for c in ch])
    assert np.all(turns[:, ~rot_cols] == 0)
    # And continuity: no frame-to-frame jump above 180 degrees in any rotation channel.
    assert np.abs(np.diff(values2[:, rot_cols], axis=0)).max() < 180.0
    m1 = read_bvh(path, to_units="cm", to_up="y")
    m2 = parse_bvh(out, to_units="cm", to_up="y")
    # At the default 6 decimals, rounding the file's own channel values (7 significant digits in places)
    # moves joints by up to 1.2e-6 cm with no conversion at all; one more decimal meets 1e-6 with margin.
    np.testing.assert_allclose(m2.world_positions(), m1.world_positions(), rtol=0, atol=2e-6)
    m7 = parse_bvh(format_bvh(read_bvh(path), precision=7), to_units="cm", to_up="y")
    np.testing.assert_allclose(m7.world_positions(), m1.world_positions(), rtol=0, atol=1e-6)


def test_rewrite_is_deterministic_and_stable(take):
    path, _, _ = take
    once = format_bvh(read_bvh(path))
    assert format_bvh(read_bvh(path)) == once
    assert format_bvh(parse_bvh(once)) == once  # writing what we wrote changes nothing
