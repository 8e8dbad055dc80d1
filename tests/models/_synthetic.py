"""A tiny 1-D pushing system whose modes switch by known STARHMM-EE-like rules (for tests).

States ``hand``, ``box`` (measured with Gaussian noise), command ``desired`` advanced by the
action a = +0.01 m per step.  The hand trails the desired position by a random lag u in
[0, 0.01) m while free, so ``desired - hand`` takes values off the 1 cm grid.

Modes (the mode of step t moves row t to row t+1):

* 0 approach: the hand moves with the desired position, the box stays;
* 1 load: hand and box stuck (the spring between desired and hand loads up by 1 cm a step);
* 2 slide: hand and box move together with the desired position.

Switching rules, evaluated on the true state at row t+1 (the seed's phi_t+1):

* 0 -> 1 when box - hand < ``CONTACT_GAP`` (the hand reached the box),
* 1 -> 2 when desired - hand > ``SLIP_PER_KG`` * mass (static friction overcome),
* 2 stays.
"""

import numpy as np

from contacthmm.data.trajectory import Trajectory

STEP = 0.01
CONTACT_GAP = 0.005
SLIP_PER_KG = 0.04
NOISE_SD = 5e-4


def simulate(mass: float, rng: np.random.Generator, n_steps: int = 30, id: str = "t") -> Trajectory:
    """One push of ``n_steps`` actions; the true modes are in ``meta:mode``."""
    lag = rng.uniform(0.0, STEP)
    n_approach = int(rng.integers(3, 8))
    hand, desired = 0.0, lag
    box = hand + STEP * n_approach
    mode = 0
    H, B, D, M = [hand], [box], [desired], []
    for _ in range(n_steps):
        M.append(mode)
        desired += STEP
        if mode == 0:
            hand += STEP
        elif mode == 2:
            hand += STEP
            box += STEP
        if mode == 0 and box - hand < CONTACT_GAP:
            mode = 1
        elif mode == 1 and desired - hand > SLIP_PER_KG * mass:
            mode = 2
        H.append(hand)
        B.append(box)
        D.append(desired)
    M.append(mode)
    states = np.column_stack([H, B]) + NOISE_SD * rng.standard_normal((n_steps + 1, 2))
    return Trajectory(id=id, states=states, state_names=("hand", "box"), actions=np.full((n_steps, 1), STEP),
                      action_names=("desired",), commands=np.array(D)[:, None], command_names=("desired",),
                      mass=float(mass), meta={"mode": np.array(M)})


def dataset(masses, per_mass: int, seed: int, n_steps: int = 30) -> list:
    rng = np.random.default_rng(seed)
    return [simulate(m, rng, n_steps, id=f"m{m:g}-{i}") for m in masses for i in range(per_mass)]
