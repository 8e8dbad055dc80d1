"""The MuJoCo scenes' physics against the closed forms it must obey (not golden numbers).

Each test steps a scene at a fine resolution (20 ms) and reads MuJoCo's own contact forces and
velocities: the slip onset at mu m g, the lift-off at m g, force balance at rest, a box that
neither tips nor flies, and mode labels that follow the contact state.
"""

import mujoco
import numpy as np
import pytest

from contacthmm.sim import GRAVITY, noiseless_liftoff_step, noiseless_slip_step
from contacthmm.sim.mujoco import LiftScene, PushScene, SLIP_SPEED
from contacthmm.sim.mujoco.lift import run_lift
from contacthmm.sim.mujoco.push import run_push
from contacthmm.sim.mujoco.scenes import contact_normal_force, lift_mjcf, push_mjcf

CHUNK = 5  # MuJoCo steps between two readings (20 ms at the scene's 4 ms step)


def _tilt(quat):
    """Angle (rad) between the box's vertical axis and the world's."""
    w, x, y, z = quat
    return float(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1)))


def _push_trace(mass, mu, box_start, seconds):
    scene = PushScene()
    model = mujoco.MjModel.from_xml_string(push_mjcf(scene, mass, mu, box_start))
    data = mujoco.MjData(model)
    fid, bid, tid = model.geom("finger").id, model.geom("box").id, model.geom("table").id
    vx = model.jnt_dofadr[model.joint("box").id]
    qz = model.jnt_qposadr[model.joint("box").id] + 2
    mujoco.mj_step(model, data, 100)  # settle
    data.ctrl[0] = scene.speed
    rows = []
    for _ in range(int(seconds / (CHUNK * scene.timestep))):
        mujoco.mj_step(model, data, CHUNK)
        rows.append((contact_normal_force(mujoco, model, data, fid, bid),
                     contact_normal_force(mujoco, model, data, bid, tid), data.qvel[vx], data.qpos[qz],
                     _tilt(data.qpos[qz + 1:qz + 5])))
    push, table, speed, z, tilt = (np.array([r[i] for r in rows]) for i in range(5))
    return push, table, speed, z, tilt


@pytest.mark.parametrize("mass, mu", [(0.6, 0.274), (1.6, 0.35)])
def test_box_starts_sliding_when_the_push_crosses_mu_m_g(mass, mu):
    limit = mu * mass * GRAVITY
    seconds = (0.05 + limit / PushScene().gain) / PushScene().speed + 4.0
    push, table, speed, z, tilt = _push_trace(mass, mu, 0.05, seconds)
    onset = int(np.argmax(speed > SLIP_SPEED))
    assert speed[onset] > SLIP_SPEED and onset > 0
    # held by static friction up to the limit, sliding once the push reaches it
    assert push[:onset].max() <= 1.02 * limit
    assert push[onset] == pytest.approx(limit, rel=0.02)
    # the push loads gradually: it was well below the limit two seconds before
    assert push[onset - 100] < 0.9 * limit
    # sane contacts: at rest the table carries the weight; sliding, the corner contacts chatter
    # from step to step, but on average they carry the weight and the push balances friction
    np.testing.assert_allclose(table[:onset], mass * GRAVITY, rtol=0.01)
    sliding = slice(onset + 50, None)
    assert table[sliding].mean() == pytest.approx(mass * GRAVITY, rel=0.01)
    assert push[sliding].mean() == pytest.approx(limit, rel=0.03)
    assert push.max() <= 1.3 * limit
    # the box neither tips (a degree at most) nor jumps; quasi-static: it never runs off at more
    # than 3x the desired speed
    np.testing.assert_allclose(z, PushScene().box_half_height, atol=2e-3)
    assert tilt.max() < np.radians(1.0)
    assert speed.max() < 3 * PushScene().speed


def _lift_trace(mass, support, seconds):
    scene = LiftScene()
    model = mujoco.MjModel.from_xml_string(lift_mjcf(scene, mass, support))
    data = mujoco.MjData(model)
    bid, sid = model.geom("box").id, model.geom("support").id
    q = model.jnt_qposadr[model.joint("lift").id]
    data.qpos[q] = support
    mujoco.mj_step(model, data, 100)
    data.ctrl[0] = scene.speed
    rows = []
    for _ in range(int(seconds / (CHUNK * scene.timestep))):
        mujoco.mj_step(model, data, CHUNK)
        rows.append((contact_normal_force(mujoco, model, data, bid, sid), data.actuator_force[0], data.qpos[q],
                     data.qvel[0]))
    return (np.array([r[i] for r in rows]) for i in range(4))


@pytest.mark.parametrize("mass, support", [(0.114, 0.0), (0.732, 0.06)])
def test_lift_leaves_the_support_when_the_pull_passes_m_g(mass, support):
    weight = mass * GRAVITY
    seconds = (support + weight / LiftScene().gain) / LiftScene().speed + 3.0
    normal, pull, height, velocity = _lift_trace(mass, support, seconds)
    off = int(np.argmax(normal == 0))
    assert normal[off] == 0 and off > 0
    assert pull[off] == pytest.approx(weight, rel=0.03)
    assert pull[:off].max() <= 1.03 * weight
    # at rest the support carries what the actuator does not: N = m g - F (pressing down first, F < 0)
    rest = slice(0, off - 10)
    np.testing.assert_allclose(normal[rest], weight - pull[rest], atol=0.01 * weight)
    # the equilibrium starts at the table: the spring presses the box by k h (to within the
    # contact's sub-millimetre penetration)
    assert pull[0] == pytest.approx(-LiftScene().gain * support, abs=LiftScene().gain * 1e-3)
    # after lift-off the box hangs on the spring and never falls back
    assert np.all(normal[off + 5:] == 0)
    assert np.all(height[off:] >= support - 1e-4)
    assert np.abs(velocity).max() < 3 * LiftScene().speed


# (the 0.1 kg box may skip the load phase: the damped finger arrives 5 mm behind its
# equilibrium, a third of the box's 1.3 cm slip offset, and the slip comes within that sample)
@pytest.mark.parametrize("mass, box_start", [(0.6, 0.05), (1.1, 0.21)])
def test_push_labels_follow_the_contact_state(mass, box_start):
    from contacthmm.sim.mujoco import simulate_push

    mu = 0.274
    traj = simulate_push(mass, box_start, n_steps=60 if mass < 1 else 90, noise=None)
    modes = traj.meta["mode"][:-1]
    hand, box = traj.value("hand"), traj.value("box")
    run = run_push(mass, mu, box_start, np.full(traj.n_steps, PushScene().speed))
    np.testing.assert_array_equal(run["hand"], hand)  # noise=None: the measured states are MuJoCo's
    moved = np.diff(box)
    # one approach, one load, one slide phase, in this order
    changes = [modes[0]] + [m for a, m in zip(modes[:-1], modes[1:]) if a != m]
    assert changes == ["approach", "load", "slide"]
    a, ld, sl = (modes == "approach"), (modes == "load"), (modes == "slide")
    assert np.all(run["finger_force"][:-1][a] == 0) and np.all(box[:-1][a] - hand[:-1][a] > 0)
    assert np.all(run["finger_force"][:-1][ld] > 0)
    # creep under static friction stays below a fifth of the slip threshold; sliding steps move
    assert np.abs(moved[ld]).max() < 0.2 * SLIP_SPEED * PushScene().sample_period
    assert np.all(moved[sl] > SLIP_SPEED * PushScene().sample_period)
    # the same slip onset as the analytic closed form (within one sample)
    first = int(np.argmax(sl))
    assert abs(first - noiseless_slip_step(mass, box_start, mu_static=mu)) <= 1


@pytest.mark.parametrize("mass, height", [(0.114, 0.0), (0.938, 0.095)])
def test_lift_labels_follow_the_contact_state(mass, height):
    from contacthmm.sim.mujoco import simulate_lift

    traj = simulate_lift(mass, height, noise=None)
    run = run_lift(mass, height, np.full(traj.n_steps, LiftScene().speed))
    modes = traj.meta["mode"][:-1]
    np.testing.assert_array_equal(modes == "lift", run["support_force"][1:] == 0)
    changes = [modes[0]] + [m for a, m in zip(modes[:-1], modes[1:]) if a != m]
    assert changes == ["load", "lift"]
    hand = traj.value("hand")
    assert np.all(np.abs(hand[:-1][modes == "load"] - height) < 1e-3)
    first = int(np.argmax(modes == "lift"))
    assert abs(first - noiseless_liftoff_step(mass, height)) <= 1
