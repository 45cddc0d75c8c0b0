"""The built-in scenarios with the NSB controller: the issue's acceptance figures (slow).

Criteria (never loosened): one connected component of the r-graph, no collision (robot centres at
least 7 cm apart at every tick), and E/d^2 <= 0.01 within 60 s simulated (the convergence time, after
which E/d^2 stays below 0.01 to the end of the 60 s run, is at most 60 s).
"""

from __future__ import annotations

import numpy as np
import pytest

from control.fleet import NSBFleetController
from control.interface import Obstacles, Rendezvous, TaskKind
from control.params import NSBParams
from flocklab import scenario as scen
from robots.model import KheperaModel

ROBOT_DIAMETER = KheperaModel().diameter_m

SEEDS = range(20)


def _figures(name: str, **overrides: object) -> list[tuple[int, float, float | None, float, int]]:
    rows = []
    for seed in SEEDS:
        sc = scen.with_overrides(scen.load(name), seed=seed, **overrides)  # type: ignore[arg-type]
        s = scen.simulate_scenario(sc)
        rows.append((seed, s.final.deviation_energy_normalized, s.convergence_time, s.min_distance,
                     s.final.components))
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("vehicle", ["integrator", "unicycle"])
def test_paper_7_flocks_over_20_seeds(vehicle: str) -> None:
    rows = _figures("paper-7", vehicle=vehicle, steps=600)
    failures = [r for r in rows
                if r[4] != 1 or r[3] < ROBOT_DIAMETER or r[1] > 0.01 or r[2] is None or r[2] > 60.0]
    energies = np.array([r[1] for r in rows])
    assert not failures, f"(seed, E/d^2, t_conv, min distance, components) failing: {failures}; " \
                         f"E/d^2 median {np.median(energies):.4f}"


def test_an_isolated_rigid_group_is_an_equilibrium_of_the_paper_law() -> None:
    # Why paper-30 starts connected: in the plane, a robot with two neighbours in range gets two
    # lattice tasks, which use both degrees of freedom and leave the rendez-vous task nothing. A
    # rhombus of four robots at the lattice scale, out of everyone else's range, therefore stays
    # where it is however far the rendez-vous point (with a uniform random start, paper-30 seed 18
    # draws such a group 0.8 m from it and ends with 2 components).
    d = 0.25
    group = np.array([[0.0, 0.0], [d, 0.0], [d / 2, d * np.sqrt(3) / 2], [d / 2, -d * np.sqrt(3) / 2]]) + 1.0
    out = NSBFleetController(NSBParams(d=d, r=0.30)).step(
        group, np.zeros_like(group), 0.0, Rendezvous(np.zeros(2)), Obstacles.none(2))
    assert np.abs(out.velocity).max() < 1e-12
    assert (out.tasks == TaskKind.LATTICE).all()


LARGE = [(name, seed) for name in ("paper-30", "lattice-50-2d") for seed in SEEDS]


@pytest.mark.slow
@pytest.mark.parametrize(("name", "seed"), LARGE)
def test_large_scenarios_end_connected_and_collision_free(name: str, seed: int) -> None:
    sc = scen.with_overrides(scen.load(name), seed=seed)
    s = scen.simulate_scenario(sc)
    assert s.final.components == 1, f"{name} seed {seed}: {s.final.components} components at {s.sim_time} s"
    assert s.connected_time is not None and s.connected_time < s.sim_time
    assert s.collision_ticks == 0 and s.min_distance >= ROBOT_DIAMETER, (name, seed, s.min_distance)


@pytest.mark.slow
def test_paper_7_with_the_lab_noise_stays_connected_and_collision_free() -> None:
    for seed in range(5):
        sc = scen.with_overrides(scen.load("paper-7"), seed=seed, noise=True)
        s = scen.simulate_scenario(sc)
        assert s.final.components == 1 and s.collision_ticks == 0


def test_builtin_scenarios_load_and_match_the_paper() -> None:
    assert {"paper-7", "paper-30", "lattice-50-2d"} <= set(scen.builtin_names())
    p7 = scen.load("paper-7")
    assert (p7.agents, p7.vehicle, p7.d, p7.r, p7.dt) == (7, "unicycle", 0.25, 0.30, 0.1)
    assert (p7.nsb.lambda_lattice, p7.nsb.lambda_rendezvous) == (0.3, 0.5)
    assert p7.rendezvous == (0.0, 0.0) and p7.rendezvous_velocity in (None, (0.0, 0.0))
    p30 = scen.load("paper-30")
    assert (p30.agents, p30.vehicle, p30.dt) == (30, "unicycle", 0.1)
    l50 = scen.load("lattice-50-2d")
    assert (l50.agents, l50.dim, l50.vehicle) == (50, 2, "integrator")
    # The same density in every built-in scenario (robots per square metre, within 1 %).
    densities = [s.agents / s.start_side**2 for s in (p7, p30, l50)]
    assert max(densities) / min(densities) == pytest.approx(1.0, abs=0.01)


def test_agents_override_keeps_the_density() -> None:
    p7 = scen.load("paper-7")
    big = scen.with_overrides(p7, agents=28)
    assert big.agents / big.start_side**2 == pytest.approx(p7.agents / p7.start_side**2)
    cube = scen.with_overrides(p7, agents=27, dim=3, vehicle="integrator")
    spacing = p7.start_side / np.sqrt(p7.agents)
    assert cube.start_side == pytest.approx(spacing * 3.0)
    assert cube.rendezvous == (0.0, 0.0, 0.0) and cube.start_centre == (0.0, 0.0, 0.0)
