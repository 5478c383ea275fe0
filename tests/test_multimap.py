"""SafetyFilter with several maps (a gate map, a pole map, ...): one row per object with its own map.

Oracles: the rows rebuilt by hand from each object's own closed-form map (tests/analytic_maps.py),
the KKT conditions of the QP (tests/kkt.py) and clarabel on the same problem; the one-map filter
(bit for bit) for a filter whose every pose uses one map.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from analytic_maps import BoxMap, SphereMap
from hypothesis import given, settings
from hypothesis import strategies as st
from kkt import kkt_residual

from sbc_cli.errors import InputError
from sbc_cli.filter.barrier import FilterConfig, FilterStatus, SafetyFilter, sbc_rows
from sbc_cli.frames import GatePose, gate_from_world_points, world_from_gate_vectors
from sbc_cli.maps.build import build_map
from sbc_cli.maps.sample import DistanceMap

clarabel = pytest.importorskip("clarabel")
import scipy.sparse as sp  # noqa: E402

CFG = FilterConfig(gamma_per_s=2.0, radius_m=0.2, alpha_mps=3.0, noise_box_mps=(0.05, 0.05, 0.02))


def clarabel_qp(A, b, u0, alpha):
    """min |u - u0|^2 s.t. A u >= b, |u| <= alpha, in clarabel's SOC form -> (u, status)."""
    m = len(b)
    Ac = np.vstack([-A.reshape(m, 3), np.zeros((1, 3)), -np.eye(3)])
    bc = np.concatenate([-b, [alpha], np.zeros(3)])
    cones = ([clarabel.NonnegativeConeT(m)] if m else []) + [clarabel.SecondOrderConeT(4)]
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
    r = clarabel.DefaultSolver(sp.csc_matrix(2 * np.eye(3)), -2 * u0, sp.csc_matrix(Ac), bc, cones, s).solve()
    return np.array(r.x), str(r.status)


def same(a, b) -> bool:
    """Every field of two FilterResults equal, bit for bit (NaN == NaN)."""
    return all(np.array_equal(np.asarray(p), np.asarray(q), equal_nan=True) for p, q in zip(a, b, strict=True))


def hand_rows(x, poses, maps, cfg):
    """A (m, 3), b (m,), d (m,) of the objects by hand: each sampled with its own map at R^T (x - t)."""
    d, g = [], []
    for pose, m in zip(poses, maps, strict=True):
        s = m.sample(gate_from_world_points(x, pose))
        d.append(float(s.distance))
        g.append(world_from_gate_vectors(np.asarray(s.gradient), pose))
    A, b = sbc_rows(np.array(d)[None], np.array(g)[None], cfg)
    return A[0], b[0], np.array(d)


# ------------------------------------------------------------------------- against the oracles

ANALYTIC = {"ball": SphereMap(radius_m=0.3), "slab": BoxMap(half_m=(0.1, 0.8, 0.6))}


@settings(max_examples=80, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.lists(st.sampled_from(["ball", "slab", 0, 1]), min_size=1, max_size=4),
)
def test_several_maps_satisfy_kkt_and_match_clarabel(seed, names):
    rng = np.random.default_rng(seed)
    filt = SafetyFilter(ANALYTIC, CFG)
    poses = [GatePose.from_yaw(rng.uniform(-2, 2, 3), rng.uniform(-math.pi, math.pi)) for _ in names]
    objects = [ANALYTIC[n] if isinstance(n, str) else list(ANALYTIC.values())[n] for n in names]
    x = rng.uniform(-2.5, 2.5, 3)
    u0 = rng.normal(size=3) * rng.uniform(0, 4)
    r = filt.filter(x[None], u0[None], poses, maps=names)
    A, b, d = hand_rows(x, poses, objects, CFG)
    np.testing.assert_allclose(r.d[0], d, rtol=0, atol=1e-12)  # each object on its own map
    if (d < 0).any():
        assert r.status[0] == FilterStatus.COLLISION
        return
    u = r.u[0]
    ref, status = clarabel_qp(A, b, u0, CFG.alpha_mps)
    scale = 1.0 + np.abs(A).max() + np.abs(b).max()
    if r.status[0] == FilterStatus.INFEASIBLE:  # clarabel finds no point clearly inside every row either
        assert status not in ("Solved", "AlmostSolved") or (A @ ref - b).min() < 1e-6 * scale
        return
    assert kkt_residual(A, b, u0, CFG.alpha_mps, u) <= 1e-9 * scale
    assert status in ("Solved", "AlmostSolved")
    if status == "Solved":
        np.testing.assert_allclose(u, ref, atol=1e-6 * scale)
    else:  # clarabel stopped short of its tolerances: ours costs no more than its point
        assert np.sum((u - u0) ** 2) <= np.sum((ref - u0) ** 2) + 1e-6 * scale
    # the one-state step gives the batch's answer, bit for bit (the maps' own sample, compiled rows)
    assert same(filt.step(x, u0, poses, maps=names), tuple(f[0] for f in r))


def test_rows_per_object_each_with_its_map():
    """Two objects at the same pose, one per map: the rows differ as their maps do."""
    filt = SafetyFilter(ANALYTIC, CFG)
    pose = GatePose.from_yaw([1.0, 0.0, 0.0], 0.0)
    x = np.array([[0.0, 0.0, 0.0]])
    r = filt.filter(x, np.zeros((1, 3)), [pose, pose], maps=["ball", "slab"])
    np.testing.assert_allclose(r.d[0], [1.0 - 0.3, 1.0 - 0.1], atol=1e-12)


# ------------------------------------------------------------------- one map: the old behaviour


@pytest.fixture(scope="module")
def real_maps(tmp_path_factory):
    d = tmp_path_factory.mktemp("multimap")
    gate = DistanceMap.load(build_map(d / "gate.h5", resolution_m=0.1).path)
    pole = DistanceMap.load(build_map(d / "pole.h5", pole=(0.1, 2.0), resolution_m=0.05, padding_m=0.6).path)
    return gate, pole


def states(seed, k, G):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-2.0, 2.0, (k, 3))
    u0 = rng.normal(size=(k, 3)) * 2.0
    poses = [GatePose.from_yaw(rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1)) for _ in range(G)]
    return x, u0, poses


def test_one_map_in_a_dict_is_the_one_map_filter_bit_for_bit(real_maps):
    gate, pole = real_maps
    x, u0, poses = states(1, 300, 3)
    old = SafetyFilter(gate, CFG)
    for new, maps in [
        (SafetyFilter({"gate": gate}, CFG), None),
        (SafetyFilter({"gate": gate}, CFG), ["gate"] * 3),
        (SafetyFilter({"": gate, "pole": pole}, CFG), None),
        (SafetyFilter({"": gate, "pole": pole}, CFG), ["", 0, ""]),
    ]:
        assert same(old.filter(x, u0, poses), new.filter(x, u0, poses, maps=maps))
        for i in range(0, 300, 7):
            a = old.step(x[i], u0[i], poses)
            assert same(a, new.step(x[i], u0[i], poses, maps=maps))
            assert same(a, tuple(f[0] for f in old.filter(x[i : i + 1], u0[i : i + 1], poses)))


def test_step_with_two_real_maps_equals_filter(real_maps):
    """The compiled one-state step with a map per pose equals the batched filter of that state."""
    gate, pole = real_maps
    filt = SafetyFilter({"gate": gate, "pole": pole}, CFG)
    x, u0, poses = states(2, 200, 4)
    names = ["gate", "pole", "pole", "gate"]
    batch = filt.filter(x, u0, poses, maps=names)
    for i in range(200):
        one = filt.filter(x[i : i + 1], u0[i : i + 1], poses, maps=names)
        assert same(filt.step(x[i], u0[i], poses, maps=names), tuple(f[0] for f in one))
        np.testing.assert_allclose(one.u[0], batch.u[i], atol=1e-12)
    # each column is that map's own lookup
    for j, m in enumerate([gate, pole, pole, gate]):
        s = m.sample(gate_from_world_points(x, poses[j]))
        np.testing.assert_array_equal(batch.d[:, j], np.where(s.collision | (s.distance <= 0), -1.0, s.distance))


def test_blocks_with_several_maps_equal_the_whole(real_maps):
    gate, pole = real_maps
    filt = SafetyFilter({"gate": gate, "pole": pole}, CFG)
    rng = np.random.default_rng(3)
    N = 40_000  # more than one block
    x = rng.uniform(-2, 2, (N, 3))
    u0 = rng.normal(size=(N, 3))
    poses = [GatePose.from_yaw([0.0, 0.0, 0.0], 0.2), GatePose.from_yaw([0.5, 0.5, 0.0], 0.0)]
    active = rng.uniform(size=(N, 2)) < 0.7
    whole = filt.filter(x, u0, poses, active=active, maps=["gate", "pole"])
    for b, part in filt.filter_blocks(x, u0, poses, active=active, maps=["gate", "pole"]):
        for w, p in zip(whole, part, strict=True):
            np.testing.assert_array_equal(w[b], p)


# ------------------------------------------------------------------------------------ errors


def test_map_choice_errors():
    filt = SafetyFilter(ANALYTIC, CFG)
    pose = GatePose.identity()
    x, u = np.zeros((1, 3)), np.zeros((1, 3))
    with pytest.raises(InputError, match="several maps .* give maps"):
        filt.filter(x, u, [pose])
    with pytest.raises(InputError, match="no map named 'pole'"):
        filt.filter(x, u, [pose], maps=["pole"])
    with pytest.raises(InputError, match="one map name or index per pose"):
        filt.filter(x, u, [pose], maps=["ball", "slab"])
    with pytest.raises(InputError, match="index < 2"):
        filt.step(x[0], u[0], [pose], maps=[5])
    with pytest.raises(InputError, match="at least one map"):
        SafetyFilter({})
    with pytest.raises(InputError, match="sample"):
        SafetyFilter({"gate": object()})
    assert SafetyFilter(ANALYTIC).map_names == ("ball", "slab")
    assert SafetyFilter(SphereMap()).map_names == ("",)


def test_step_follows_a_change_of_maps_between_calls(real_maps):
    """step keeps the last maps argument's indices: another argument (or another default) is seen."""
    gate, pole = real_maps
    filt = SafetyFilter({"": gate, "pole": pole}, CFG)
    x, u0, poses = states(4, 3, 2)
    for names in (["", "pole"], ["pole", ""], ["pole", "pole"], None, ["", "pole"]):
        one = filt.filter(x[:1], u0[:1], poses, maps=names)
        assert same(filt.step(x[0], u0[0], poses, maps=names), tuple(f[0] for f in one))
    filt.dmap = pole  # the default map replaced: poses without maps follow it
    assert same(filt.step(x[0], u0[0], poses), tuple(f[0] for f in filt.filter(x[:1], u0[:1], poses)))
    np.testing.assert_array_equal(filt.step(x[0], u0[0], poses).d, filt.step(x[0], u0[0], poses, maps=[1, 1]).d)
