"""Gymnasium environments (quadblf.envs): API, physics, evaluator, termination, vector env.

Each physics check compares with a computation made here: an independent
integration (scipy) of eq. (2) with the input mapped by this file's own
formulas, ``simulate()`` with the same scenario, the constraint ratios and the
tilt condition recomputed from the returned state, and Gymnasium's own
``SyncVectorEnv`` over single environments.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import SyncVectorEnv  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from quadblf import MAMBO, PlantSettings, SimSettings, simulate  # noqa: E402
from quadblf.control import BLF, BLF_MAMBO_GAINS  # noqa: E402
from quadblf.envs import EnvSettings, MamboTrackEnv, MamboTrackVectorEnv  # noqa: E402
from quadblf.errors import ConfigError  # noqa: E402
from quadblf.model.constraints import Constraints, constraint_violations  # noqa: E402
from quadblf.model.dynamics import paper_dynamics  # noqa: E402
from quadblf.references import Circle, Hover  # noqa: E402

AXES = ("phi", "theta", "psi", "z", "x", "y")
SHORT = SimSettings(duration=0.3, dt=1e-3, controller_rate=100.0)
V = MAMBO
SPAN = V.omega_max**2 - V.omega_min**2


def _mixer() -> np.ndarray:
    """Eq. (3) as a matrix, written out here: squared rotor speeds -> U1..U4."""
    b, l, d = V.b, V.l, V.d
    return np.array(
        [
            [b, b, b, b],
            [b * l, -b * l, -b * l, b * l],
            [b * l, b * l, -b * l, -b * l],
            [-d, d, -d, d],
        ]
    )


def _thrust_torques(a: np.ndarray) -> np.ndarray:
    """docs/envs.md: U1 = m g (1 + a1), U2..U4 = a * (l b span, l b span, 2 d span)."""
    return np.array([V.m * V.g * (1 + a[0]), a[1] * V.l * V.b * SPAN, a[2] * V.l * V.b * SPAN,
                     a[3] * 2 * V.d * SPAN])  # fmt: skip


@pytest.mark.parametrize("action", ["thrust_torques", "rotor", "residual"])
def test_check_env_passes(action: str) -> None:
    env = MamboTrackEnv(action=action, simulation=SHORT)
    check_env(env, skip_render_check=True)


def test_registered_and_make() -> None:
    env = gym.make("quadblf/MamboTrack-v0", action="thrust_torques", simulation=SHORT)
    obs, info = env.reset(seed=3)
    assert obs.shape == (25,) and set(info["bound_ratio"]) == set(AXES)
    venv = gym.make_vec(
        "quadblf/MamboTrack-v0", num_envs=2, vectorization_mode="vector_entry_point",
        action="thrust_torques", simulation=SHORT,
    )  # fmt: skip
    assert isinstance(venv.unwrapped, MamboTrackVectorEnv)
    assert venv.reset(seed=3)[0].shape == (2, 25)


def _rollout(env: MamboTrackEnv, seed: int, n: int) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))
        out.append(np.append(obs, [r, term, trunc]))
        if term or trunc:
            break
    return out


def test_same_seed_same_rollout_with_noise_and_turbulence() -> None:
    from quadblf.model.wind import DrydenTurbulence, WindModel

    wind = WindModel(turbulence=DrydenTurbulence.low_altitude(3.0, 1.0))
    s = EnvSettings(
        action="thrust_torques", simulation=SHORT, wind=wind,
        plant=PlantSettings(drag_area=0.008, noise_std={"phi": 0.01, "x": 0.02}),
    )  # fmt: skip
    a = _rollout(MamboTrackEnv(s), 11, 20)
    b = _rollout(MamboTrackEnv(s), 11, 20)
    c = _rollout(MamboTrackEnv(s), 12, 20)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[5], c[5])


def test_constant_thrust_action_matches_an_independent_integration() -> None:
    """Held U from this file's mapping, integrated by scipy's DOP853 on eq. (2)."""
    a = np.array([0.05, 0.02, -0.015, 0.03])
    x0 = np.zeros(12)
    x0[6] = 1.0  # start on the reference's height: no barrier in 0.3 s
    env = MamboTrackEnv(action="thrust_torques", simulation=SHORT, reference=Hover(), x0_spread={})
    env.reset(seed=0, options={"x0": x0})
    states = []
    for _ in range(20):
        _, _, term, trunc, info = env.step(a.astype(np.float32))
        assert not (term or trunc)
        states.append(info["state"])
    u = _thrust_torques(a.astype(np.float32).astype(float))
    np.testing.assert_allclose(info["u_applied"], u, rtol=1e-12)
    w = np.sqrt(np.linalg.solve(_mixer(), u))
    wr = w[3] + w[1] - w[0] - w[2]
    sol = solve_ivp(lambda t, x: paper_dynamics(x, u, wr), (0.0, 0.2), x0,
                    method="DOP853", rtol=1e-12, atol=1e-12, t_eval=np.arange(1, 21) * 0.01)  # fmt: skip
    np.testing.assert_allclose(np.array(states), sol.y.T, rtol=1e-8, atol=1e-10)


def test_rotor_action_is_the_mixed_squared_speeds() -> None:
    a = np.array([0.2, -0.1, 0.4, 0.0], dtype=np.float32)
    env = MamboTrackEnv(action="rotor", simulation=SHORT)
    env.reset(seed=1)
    _, _, _, _, info = env.step(a)
    w2 = V.omega_min**2 + (a.astype(float) + 1) / 2 * SPAN
    np.testing.assert_allclose(info["u_applied"], _mixer() @ w2, rtol=1e-12)
    np.testing.assert_allclose(info["rotor_speeds"], np.sqrt(w2), rtol=1e-12)


def test_zero_residual_equals_simulate() -> None:
    """A BLF with a zero residual is simulate() of the BLF: rigid body, motor lag,
    saturation, wind through drag, measurement noise; states and episode metrics."""
    sim = SimSettings(duration=1.0, dt=1e-3, controller_rate=100.0)
    t_w = np.arange(0, 1.2, 0.01)
    wind = np.stack([0.5 + 0.3 * np.sin(2 * t_w), 0.2 * np.cos(t_w), 0 * t_w], axis=1)
    plant = PlantSettings(model="rigid_body", rotor_saturation=True, motor_time_constant=0.02,
                          drag_area=0.008, noise_std={"phi": 0.002, "x": 0.005})  # fmt: skip
    ref = Circle()
    blf = BLF(gains=BLF_MAMBO_GAINS)  # the paper's gains leave their barrier with saturation
    env = MamboTrackEnv(action="residual", controller=blf, simulation=sim, reference=ref,
                        plant=plant, wind=wind)  # fmt: skip
    obs, info = env.reset(seed=5)
    x0 = info["state"]
    states = [x0]
    while True:
        obs, r, term, trunc, info = env.step(np.zeros(4, dtype=np.float32))
        states.append(info["state"])
        if term or trunc:
            break
    assert trunc and not term and info["status"] == "completed"
    plant_n = PlantSettings(model="rigid_body", rotor_saturation=True, motor_time_constant=0.02,
                            drag_area=0.008, noise_std={"phi": 0.002, "x": 0.005},
                            noise_seed=info["noise_seed"])  # fmt: skip
    res = simulate(blf, ref, plant=plant_n, settings=sim, x0=x0, wind=wind)
    assert res.success
    np.testing.assert_allclose(np.array(states), res.x[::10], rtol=1e-12, atol=1e-12)
    m_env, m_sim = info["metrics"], res.metrics()
    for a in AXES:
        assert m_env["rmse"][a] == pytest.approx(m_sim["rmse"][a], rel=1e-9, abs=1e-12)
    cv = constraint_violations(res, blf.constraints)
    for a in AXES:
        got = m_env["constraint_violations"][a]
        assert got["count"] == cv[a]["count"]
        assert got["peak_ratio"] == pytest.approx(cv[a]["peak_ratio"], rel=1e-9)


def _ratios(info: dict, ref, constraints: Constraints) -> np.ndarray:
    """e = actual - desired (desired attitude 0 in the direct modes) over its bound."""
    x = info["state"]
    s = ref.evaluate(info["t"])
    desired = [0.0, 0.0, s.yaw[0], s.position[0, 2], s.position[0, 0], s.position[0, 1]]
    actual = [x[0], x[2], x[4], x[6], x[8], x[10]]
    b = constraints.bounds()
    e = np.array(actual) - np.array(desired)
    return e, np.where(e >= 0, e / b[:, 1], e / b[:, 0])


def test_info_ratios_and_barrier_termination_match_the_state() -> None:
    cons = Constraints(x=0.03, y=(-0.02, 0.04))
    ref = Hover(position=(0.0, 0.0, 0.0))
    env = MamboTrackEnv(action="thrust_torques", simulation=SimSettings(duration=2.0, controller_rate=50.0),
                        reference=ref, constraints=cons, x0_spread={})  # fmt: skip
    env.reset(seed=0)
    a = np.array([0.0, 0.003, -0.004, 0.0], dtype=np.float32)  # rolls and pitches: drifts in x, y
    for _ in range(100):
        _, _, term, trunc, info = env.step(a)
        e, ratio = _ratios(info, ref, cons)
        np.testing.assert_allclose([info["errors"][k] for k in AXES], e, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(
            [info["bound_ratio"][k] for k in AXES], ratio, rtol=1e-12, atol=1e-15
        )
        assert term == bool(np.any(ratio >= 1.0))
        if term:
            break
    assert term and info["status"] == "barrier_left" and not trunc
    assert info["metrics"]["event"]["quantity"] in ("x", "y")


def test_tilt_termination_at_the_first_step_past_the_limit() -> None:
    """Terminated exactly when |phi| or |theta| >= tilt_limit, at the same RK4 step
    whatever the agent's rate (an agent at every step sees each state)."""
    a = np.array([0.0, 0.02, 0.0, 0.0], dtype=np.float32)
    ends = []
    for rate in (100.0, 1000.0):
        s = SimSettings(duration=3.0, controller_rate=rate, tilt_limit=math.radians(60))
        env = MamboTrackEnv(action="thrust_torques", simulation=s, terminate_on_barrier=False,
                            x0_spread={})  # fmt: skip
        env.reset(seed=0)
        while True:
            _, _, term, trunc, info = env.step(a)
            x = info["state"]
            assert term == (max(abs(x[0]), abs(x[2])) >= s.tilt_limit)
            if term or trunc:
                break
        assert term and info["status"] == "tilt_limit"
        ends.append(info["t"])
    assert ends[0] == pytest.approx(ends[1], abs=1e-12)


def test_vector_env_equals_single_envs_with_autoreset() -> None:
    s = EnvSettings(action="thrust_torques", simulation=SimSettings(duration=0.05, controller_rate=100.0),
                    plant=PlantSettings(noise_std={"x": 0.01}))  # fmt: skip
    n = 3
    venv = MamboTrackVectorEnv(n, s)
    ref = SyncVectorEnv([lambda: MamboTrackEnv(s) for _ in range(n)])
    o1, _ = venv.reset(seed=7)
    o2, _ = ref.reset(seed=7)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(14):
        act = rng.uniform(-1, 1, (n, 4)).astype(np.float32)
        r1 = venv.step(act)
        r2 = ref.step(act)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        ended += int(np.sum(r1[2] | r1[3]))
    assert ended >= n  # every drone finished at least one episode and was reset


def test_bad_settings_raise_config_error() -> None:
    with pytest.raises(ConfigError, match="env.action"):
        EnvSettings(action="throttle")
    with pytest.raises(ConfigError, match="env.x0_spread.x"):
        EnvSettings(x0_spread={"x": -1.0})
    env = MamboTrackEnv(action="thrust_torques", simulation=SHORT)
    with pytest.raises(ConfigError, match="reset"):
        env.step(np.zeros(4, dtype=np.float32))


def _example(name: str):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_random_policy_example_runs() -> None:
    out = _example("random_policy").main(episodes=2, seed=3)
    assert len(out) == 2
    for ep in out:
        assert ep["status"] in ("completed", "barrier_left", "tilt_limit")
        # the episode's metrics come from the same evaluator as the per-step ratios
        peak = max(v["peak_ratio"] for v in ep["violations"].values())
        assert peak >= ep["peak_bound_ratio"] - 1e-12


def test_sb3_residual_example_runs_a_few_hundred_steps() -> None:
    pytest.importorskip(
        "stable_baselines3",
        reason="stable-baselines3 is not installed (pip install '.[rl]'; it is in the test extra)",
    )
    out = _example("train_residual_sb3").main(
        total_timesteps=256, n_steps=128, duration=1.0, evaluate_after=False
    )
    assert out["model"].num_timesteps >= 256


def test_same_step_autoreset_agrees_with_next_step() -> None:
    """SAME_STEP returns in one step what NEXT_STEP returns in two: the final
    observation (in info) and the next episode's first observation."""
    s = EnvSettings(
        action="thrust_torques", simulation=SimSettings(duration=0.03, controller_rate=100.0)
    )
    nxt = MamboTrackVectorEnv(2, s)
    same = MamboTrackVectorEnv(2, s, autoreset_mode="SameStep")
    nxt.reset(seed=4)
    same.reset(seed=4)
    a = np.zeros((2, 4), dtype=np.float32)
    for _ in range(2):
        np.testing.assert_array_equal(nxt.step(a)[0], same.step(a)[0])
    o_n, _, _, trunc_n, _ = nxt.step(a)  # the third step ends both episodes (0.03 s)
    o_s, _, _, trunc_s, info = same.step(a)
    assert trunc_n.all() and trunc_s.all() and info["_final_obs"].all()
    np.testing.assert_array_equal(np.stack(info["final_obs"]), o_n)
    o_n2, r_n2, _, _, _ = nxt.step(a)  # NEXT_STEP resets now
    np.testing.assert_array_equal(o_s, o_n2)
    assert np.all(r_n2 == 0.0)
