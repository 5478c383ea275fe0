"""The long compiled kernels run in bounded pieces with an interrupt check between them (issue 14/17).

A piece is bounded by work (point-triangle evaluations, points sampled), never by time; the
results do not depend on how the work is cut.
"""

from __future__ import annotations

import signal
import threading
import time

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from sbc_cli import interrupts
from sbc_cli.gate import square_gate
from sbc_cli.geometry import _distance_kernels as K
from sbc_cli.geometry import distance
from sbc_cli.geometry.distance import esdf_on_grid, winding_number
from sbc_cli.geometry.grid import grid_from_bounds
from sbc_cli.geometry.mesh import Obstacle
from sbc_cli.maps import _sample_kernels
from sbc_cli.maps import sample as sample_mod
from sbc_cli.maps.format import MapData

GRID = grid_from_bounds([-1.5, 1.5, -1.5, 1.5, -1.5, 1.5], 0.15)


def _sphere(closed: bool = True) -> Obstacle:
    s = trimesh.creation.icosphere(2)
    faces = np.array(s.faces) if closed else np.array(s.faces[:-20])
    return Obstacle(np.array(s.vertices), faces, closed)


def _interrupt_after(monkeypatch, module, name: str, calls: int = 1) -> list:
    """Wrap ``module.name`` so that a signal 'arrives' during its ``calls``-th call; returns the call log."""
    original = getattr(module, name)
    log = []

    def wrapped(*args):
        log.append(len(args[0]))
        out = original(*args)
        if len(log) == calls:
            monkeypatch.setattr(interrupts, "_signal_received", signal.SIGINT)
        return out

    monkeypatch.setattr(module, name, wrapped)
    return log


@pytest.mark.parametrize("closed, budget", [(True, 2000), (False, 5000)])
def test_small_pieces_give_the_same_map(monkeypatch, closed, budget):
    """Coarse cells in groups of a few, fine cells cut into sub-cells, winding numbers in pieces."""
    obstacle = _sphere(closed)
    grid = grid_from_bounds([-1.5, 1.5, -1.5, 1.5, -1.5, 1.5], 0.25)
    d0, g0 = esdf_on_grid(obstacle, grid)
    monkeypatch.setattr(distance, "PIECE_PAIRS", budget)
    calls = _interrupt_after(monkeypatch, K, "cell_distances", calls=10**9)
    d1, g1 = esdf_on_grid(obstacle, grid)
    assert len(calls) > 20
    np.testing.assert_array_equal(d1, d0)
    np.testing.assert_array_equal(g1, g0)


def test_centre_distances_in_pieces_of_triangles(monkeypatch):
    query = distance.SurfaceQuery(_sphere())
    centres = np.random.default_rng(0).uniform(-2, 2, (7, 3))
    whole = K.centre_distances(centres, query.tris)
    monkeypatch.setattr(distance, "PIECE_PAIRS", 7 * 50)  # 50 of the 320 triangles a piece
    calls = _interrupt_after(monkeypatch, K, "centre_distances", calls=10**9)
    np.testing.assert_array_equal(distance._centre_distances(centres, query.tris), whole)
    assert len(calls) == 7


def test_esdf_stops_within_one_piece(monkeypatch):
    monkeypatch.setattr(distance, "PIECE_PAIRS", 20_000)
    calls = _interrupt_after(monkeypatch, K, "cell_distances")
    with pytest.raises(interrupts.Interrupted):
        esdf_on_grid(square_gate(), GRID, consume=lambda *a: None)
    assert len(calls) == 1


def test_a_piece_is_bounded_by_work(monkeypatch):
    budget = 50_000
    monkeypatch.setattr(distance, "PIECE_PAIRS", budget)
    obstacle = _sphere()
    calls = _interrupt_after(monkeypatch, K, "centre_distances", calls=10**9)
    seen = []
    original = K.cell_distances

    def cells(ps, fstart, fcount, *rest):
        seen.append(int(fcount.sum()))
        return original(ps, fstart, fcount, *rest)

    monkeypatch.setattr(K, "cell_distances", cells)
    esdf_on_grid(obstacle, GRID, consume=lambda *a: None)
    # a coarse group is at most budget / faces cells; a fine piece at most 2 budgets of (points + 1) x candidates
    assert max(calls) * len(obstacle.faces) <= budget
    assert max(seen) <= 2 * budget and len(seen) > 10


def test_winding_numbers_stop_within_one_piece(monkeypatch):
    monkeypatch.setattr(distance, "PIECE_PAIRS", 1 << 14)
    obstacle = _sphere(closed=False)
    points = np.random.default_rng(0).uniform(-1, 1, (5000, 3))
    w0 = winding_number(points, obstacle)
    calls = _interrupt_after(monkeypatch, K, "winding_numbers")
    with pytest.raises(interrupts.Interrupted):
        winding_number(points, obstacle)
    assert len(calls) == 1
    monkeypatch.setattr(interrupts, "_signal_received", None)
    monkeypatch.setattr(distance, "_WINDING_MIN_POINTS", 8)  # pieces of triangles too
    np.testing.assert_allclose(winding_number(points, obstacle), w0, rtol=0, atol=1e-12)


def test_map_sampling_stops_within_one_piece(monkeypatch):
    grid = grid_from_bounds([-1, 1, -1, 1, -1, 1], 0.5)
    d = np.ones(grid.shape, np.float32)
    g = np.zeros((*grid.shape, 3), np.float32)
    g[..., 0] = 1
    dmap = sample_mod.DistanceMap(MapData(grid, d, g, {}))
    points = np.random.default_rng(0).uniform(-2, 2, (1000, 3))
    whole = dmap.sample(points)
    monkeypatch.setattr(sample_mod, "SAMPLE_PIECE", 64)
    pieces = dmap.sample(points)
    for a, b in zip(whole, pieces, strict=True):
        np.testing.assert_array_equal(a, b)
    calls = _interrupt_after(monkeypatch, _sample_kernels, "sample_map")
    with pytest.raises(interrupts.Interrupted):
        dmap.sample(points)
    assert calls == [64]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.0, 1e-300, 3.7e3]), max_size=80), st.integers(0, 3))
def test_stable_sort_is_numpys_stable_argsort(keys, tail):
    """The cells' hand-written sort orders like ``np.argsort(kind="mergesort")``, ties in input order."""
    key = np.array(keys + [9.0] * tail)  # entries past n stay where they are
    val = np.arange(len(key), dtype=np.int64) * 7
    n = len(keys)
    order = np.argsort(key[:n], kind="mergesort")
    want_key, want_val = key[:n][order], val[:n][order]
    K._stable_sort(key, val, n)
    np.testing.assert_array_equal(key[:n], want_key)
    np.testing.assert_array_equal(val[:n], want_val)
    assert (key[n:] == 9.0).all() and (val[n:] == 7 * np.arange(n, n + tail)).all()


@pytest.mark.parametrize("closed", [True, False])
def test_the_map_does_not_depend_on_the_thread_count(monkeypatch, closed):
    obstacle = _sphere(closed)
    grid = grid_from_bounds([-1.5, 1.5, -1.5, 1.5, -1.5, 1.5], 0.1)
    monkeypatch.setattr(K, "_threads", lambda: 1)
    d1, g1 = esdf_on_grid(obstacle, grid)
    for n in (2, 5):
        monkeypatch.setattr(K, "_threads", lambda n=n: n)
        dn, gn = esdf_on_grid(obstacle, grid)
        np.testing.assert_array_equal(dn, d1)
        np.testing.assert_array_equal(gn, g1)


def test_an_interrupt_drops_the_spans_not_started_and_leaves_no_thread(monkeypatch):
    monkeypatch.setattr(K, "_threads", lambda: 2)
    started = []

    def run(a, b):
        started.append(a)
        time.sleep(0.05)
        if a == 0:
            raise interrupts.Interrupted(signal.SIGINT)

    with pytest.raises(interrupts.Interrupted):
        K._run_threaded(run, np.arange(41))
    assert 2 <= len(started) < 10
    assert not [t for t in threading.enumerate() if t.name.startswith("sbc-distance")]
