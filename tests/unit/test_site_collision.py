"""The arm's collision model (:mod:`robot_site.safety.collision`) on the five arms: which pairs it
checks, clear at home, distances against an independent check on the raw geometry
(``tests.support.collision``), the rate rows against finite differences, penetration, the held object,
obstacles, and the cost of one update."""

from __future__ import annotations

import functools
import time

import numpy as np
import pytest

from robot_site.config import ObstacleConfig, SafetyConfig
from robot_site.kinematics.loader import load_robot
from robot_site.kinematics.workspace import solve_pose, tool_down
from robot_site.safety.collision import HELD, TABLE, TOOL, CollisionModel, PairKind
from experiment.arms import example_urdf
from tests.support.collision import pair_distances, smallest_per_kind

DH_ARMS = ("grb3016", "puma560", "fr3")
URDF_ARMS = ("ur5_robot.urdf", "panda.urdf")
ARMS = DH_ARMS + URDF_ARMS
#: per arm: link–link pairs, then pairs of each kind (SELF, SCENE, TOOL_TABLE), then those with the held object
PAIR_COUNTS = {
    "grb3016": (5, 11, 4, 1, 3),
    "puma560": (3, 9, 3, 1, 3),
    "fr3": (8, 16, 5, 1, 4),
    "ur5_robot.urdf": (17, 26, 6, 1, 5),
    "panda.urdf": (20, 32, 9, 1, 6),
}


@functools.cache
def robot(name: str):
    return load_robot(example_urdf(name) if name.endswith(".urdf") else name)


@functools.cache
def collision_model(name: str) -> CollisionModel:
    return CollisionModel(robot(name), SafetyConfig())


def postures(name: str, count: int, seed: int = 1) -> np.ndarray:
    r = robot(name)
    return np.random.default_rng(seed).uniform(r.q_min, r.q_max, (count, r.n))


def distances(model: CollisionModel, q: np.ndarray, holding: bool = True) -> dict[str, float]:
    p = model.update(q, holding, np.inf)
    return dict(zip(p.names, p.distance_m.tolist()))


@pytest.mark.parametrize("name", ARMS)
def test_pair_counts(name):
    model = collision_model(name)
    arm = {TOOL, HELD, TABLE}
    link_pairs = [p for p in model.pairs if p.kind is PairKind.SELF and not {p.a, p.b} & arm]
    counts = (len(link_pairs), *(sum(p.kind is k for p in model.pairs) for k in PairKind),
              sum(HELD in (p.a, p.b) for p in model.pairs))
    assert counts == PAIR_COUNTS[name]
    assert not any(HELD in (p.a, p.b) and TABLE in (p.a, p.b) for p in model.pairs)
    assert all(p.stop_margin_m == {PairKind.SELF: 0.01, PairKind.SCENE: 0.02, PairKind.TOOL_TABLE: 0.003}[p.kind]
               for p in model.pairs)


def test_srdf_and_the_rules_decide_the_disabled_pairs():
    ur5 = collision_model("ur5_robot.urdf")
    assert sum(why == "srdf" for why in ur5.disabled.values()) == 10  # ur5.srdf's disable_collisions
    assert ur5.disabled["wrist_2_link–tool"] == "adjacent"  # wrist_3 carries the tool, wrist_2 carries wrist_3
    # mounted or turning about the vertical only: no table pair
    assert not any(TABLE in (p.a, p.b) and {"base_link", "shoulder_link"} & {p.a, p.b} for p in ur5.pairs)
    puma = collision_model("puma560")
    assert "always" not in puma.disabled.values()  # the zero-length wrist has no geometry to collide
    assert {p.a for p in puma.pairs} | {p.b for p in puma.pairs} >= {"pedestal", "shoulder", "elbow", "wrist_roll"}
    assert not {"waist", "wrist_bend", "wrist_swivel"} & ({p.a for p in puma.pairs} | {p.b for p in puma.pairs})
    assert puma.disabled["wrist_roll–tool"] == "adjacent"  # the forearm carries the tool through the wrist
    grb = collision_model("grb3016")
    assert not any(TABLE in (p.a, p.b) and "j1_base" in (p.a, p.b) for p in grb.pairs)


@pytest.mark.parametrize("name", ARMS)
@pytest.mark.parametrize("holding", [False, True])
def test_home_is_clear(name, holding):
    p = collision_model(name).update(robot(name).q_home, holding, np.inf)
    assert p.min_clearance_m > 0, p.closest_pair
    assert np.all(p.clearance_m > 0)
    assert p.min_clearance_m == pytest.approx(p.clearance_m.min())
    held = {n for n in p.names if HELD in n}
    assert held == {q.name for q in collision_model(name).pairs
                    if HELD in (q.a, q.b) and (holding or q.kind is PairKind.SELF)}


@pytest.mark.parametrize("name", URDF_ARMS)
def test_hulls_are_conservative_and_close_to_the_meshes(name):
    """Over 15 postures without contact (a mesh's distance is 0 in contact, no depth); the
    independent check's own hulls (per geometry) are conservative too."""
    model, config, diffs, check_diffs = collision_model(name), SafetyConfig(), [], []
    clear = [q for q in postures(name, 400, seed=5) if model.update(q, True, np.inf).min_distance_m > 0]
    for q in clear[:15]:
        hull = distances(model, q)
        raw = pair_distances(robot(name), config, model.pairs, q, hulls=False)
        check_hull = pair_distances(robot(name), config, model.pairs, q)
        diffs += [raw[k] - hull[k] for k in hull]
        check_diffs += [raw[k] - check_hull[k] for k in hull]
    diffs = np.array(diffs)
    assert len(diffs) == 15 * len(model.pairs)
    assert diffs.min() > -1e-6 and min(check_diffs) > -1e-6  # a hull's distance is never longer than the mesh's
    assert np.median(diffs) < 1e-3 and diffs.max() < 0.03  # UR5: up to 23 mm in the forearm's hollow


@pytest.mark.parametrize("name", DH_ARMS)
def test_capsules_match_the_independent_check(name):
    model, config = collision_model(name), SafetyConfig()
    for q in postures(name, 30, seed=6):
        for holding in (False, True):
            p = model.update(q, holding, np.inf)
            ours = {k: min((d for n, d in zip(p.names, p.distance_m) if _kind(model, n) is k), default=np.inf)
                    for k in PairKind}
            theirs = smallest_per_kind(robot(name), config, model.pairs, q, holding)
            for kind in PairKind:  # GJK stops within 1e-6 of the table's 4 m
                assert ours[kind] == pytest.approx(theirs[kind], abs=1e-5), (kind, q)


def _kind(model: CollisionModel, pair_name: str) -> PairKind:
    return next(p.kind for p in model.pairs if p.name == pair_name)


@pytest.mark.parametrize("name", ARMS)
def test_rate_rows_match_finite_differences(name):
    """J_d against central differences (h = 1 mrad) of every pair, holding, at 20 postures; where
    the one-sided differences disagree, the witness points switch within ±h: left out."""
    model, r, h = collision_model(name), robot(name), 1e-3
    checked = total = 0
    for q in postures(name, 20, seed=7):
        p = model.update(q, True, np.inf)
        d0, rows = p.distance_m.copy(), p.rate_rows.copy()
        forward, backward = np.zeros((2, len(d0), r.n))
        for j, e in enumerate(np.eye(r.n)):
            forward[:, j] = (model.update(q + h * e, True, np.inf).distance_m - d0) / h
            backward[:, j] = (d0 - model.update(q - h * e, True, np.inf).distance_m) / h
        smooth = np.all(np.abs(forward - backward) < 2e-3, axis=1)
        assert np.all(np.abs(0.5 * (forward + backward) - rows)[smooth] < 1e-3)
        checked, total = checked + smooth.sum(), total + len(d0)
    assert checked > 0.85 * total


def test_penetration_is_negative_and_its_rate_points_out():
    """The GRB3016's tool 20 mm into the table: distance −25 mm (the fingertips are 5 mm past the
    TCP); the rate row gives +1 m/s for the TCP rising at 1 m/s."""
    name = "grb3016"
    r, model = robot(name), collision_model(name)
    x, y = np.mean(r.cell.region_x_m), np.mean(r.cell.region_y_m)
    q = solve_pose(r, r.q_home, tool_down((x, y, r.cell.table_z_m - 0.02)))
    assert q is not None
    p = model.update(q, False, 0.0)
    assert p.closest_pair == "tool–table" and p.min_clearance_m < 0
    k = p.names.index("tool–table")
    assert p.distance_m[k] == pytest.approx(-0.025, abs=1e-6)
    dq = np.linalg.pinv(r.jacobian(q)) @ [0, 0, 1.0, 0, 0, 0]
    assert p.rate_rows[k] @ dq == pytest.approx(1.0, abs=1e-6)


def test_held_object_against_the_cell_only_while_holding_against_the_arm_always():
    """With an obstacle, so that the held object has pairs with the cell: those count only while
    holding; its pairs with the arm itself count open or closed (a box closed on where the arm
    folds would start inside it)."""
    name = "grb3016"
    r = robot(name)
    T = r.fk(r.q_home)
    config = SafetyConfig(obstacle=[ObstacleConfig(name="post", shape="cylinder", radius_m=0.04, length_m=0.6,
                                                   xyz_m=(T[0, 3] + 0.3, T[1, 3], 0.3))])
    config.validate()
    model, q = CollisionModel(r, config), r.q_home
    with_arm = {p.name for p in model.pairs if HELD in (p.a, p.b) and p.kind is PairKind.SELF}
    with_cell = {p.name for p in model.pairs if HELD in (p.a, p.b) and p.kind is not PairKind.SELF}
    assert with_arm and with_cell
    for holding, expected in ((False, with_arm), (True, with_arm | with_cell), (False, with_arm)):  # and off again
        assert {n for n in model.update(q, holding, np.inf).names if HELD in n} == expected, holding


def test_obstacles_from_the_config():
    """A box 95 mm below the GRB3016's tool at home and a cylinder beside its elbow: pairs with
    the moving links, the tool and the held object (SCENE), distances as the independent check's."""
    name = "grb3016"
    r = robot(name)
    T = r.fk(r.q_home)
    tip_z = T[2, 3] - 0.005
    config = SafetyConfig(obstacle=[
        ObstacleConfig(name="crate", shape="box", size_m=(0.1, 0.1, 0.1),
                       xyz_m=(T[0, 3], T[1, 3], tip_z - 0.095 - 0.05)),
        ObstacleConfig(name="post", shape="cylinder", radius_m=0.04, length_m=0.6, xyz_m=(0.1, 0.35, 0.3),
                       rpy_deg=(10.0, 0.0, 0.0))])
    config.validate()
    model = CollisionModel(r, config)
    for obstacle in ("crate", "post"):
        partners = {p.a if p.b == obstacle else p.b for p in model.pairs if obstacle in (p.a, p.b)}
        assert partners == {"j2_shoulder", "j3_elbow", "j4_forearm_roll", "j6_flange", TOOL, HELD, "j1_base"}
        assert all(p.kind is PairKind.SCENE for p in model.pairs if obstacle in (p.a, p.b))
    ours = distances(model, r.q_home, holding=False)
    assert ours["tool–crate"] == pytest.approx(0.095, abs=1e-6)
    for q in [r.q_home, *postures(name, 10, seed=8)]:
        ours = distances(model, q)
        theirs = pair_distances(r, config, model.pairs, q)
        for k in (k for k in ours if "crate" in k or "post" in k):  # GJK on a cylinder: within a few µm
            assert ours[k] == pytest.approx(theirs[k], abs=1e-5), k


@pytest.mark.parametrize("name", ARMS)
def test_update_cost(name):
    """Median time of one ``update`` over 2000 random postures, rate rows within the slow-down
    margin (printed with ``-s``; the aim is 100 µs, asserted only against a gross regression)."""
    model, config = collision_model(name), SafetyConfig()
    times = []
    for q in postures(name, 2000, seed=9):
        t0 = time.perf_counter()
        p = model.update(q, False, config.slowdown_margin_m)
        times.append(time.perf_counter() - t0)
    median_us = 1e6 * float(np.median(times))
    print(f"{name}: {len(model.pairs)} pairs, update median {median_us:.0f} µs, "
          f"p90 {1e6 * np.percentile(times, 90):.0f} µs, {len(p.names)} near pairs at the last posture")
    assert median_us < 1000
