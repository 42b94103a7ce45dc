"""A scripted reference policy for Humanoid-Dir: an LQR that keeps the humanoid standing (it does not walk).

Walking near Bayes-optimally (find the direction from the reward in a step or two, then walk there fast) is
not something a short script does, so this policy sets a lower bar: it survives the whole sub-episode and
collects the alive bonus, ~5 a step. It ignores the reward and so never learns the direction.

How it stands:

* The humanoid's feet are spheres: on them the body is an inverted pendulum and a PD law holding a joint pose
  falls within ~30-150 steps. The policy balances actively with a linear-quadratic regulator (LQR).
* Standing pose: the initial pose of humanoid.xml with the knees bent by 0.2 rad (the knee's range ends at
  -2 degrees, so a straight knee sits on its limit) and the hips flexed by half that. Its torso height and
  pitch are solved so that, standing on the floor at rest, the contact forces carry the weight and no torque
  is left on the free joint (``mj_inverse``); the actuator controls that hold the joints there come from the
  same inverse dynamics.
* Model: one env step (5 physics steps) linearised around that pose by centred finite differences, state
  (position deviation in MuJoCo's tangent space: 23, velocities: 23), 17 controls. The differences run on a
  copy of the model that uses MuJoCo's Newton solver at a tight tolerance: humanoid.xml's PGS solver stops at
  its own tolerance, so differences through it are noise at small steps (an LQR built on them fell within
  ~50-80 steps; this one stands).
* Cost: 100 |COM - feet midpoint|^2 in the floor plane (linearised through the Jacobians) + 3 |joint
  deviations|^2 + 0.3 |velocities|^2 + 10 |ctrl - ctrl0|^2. Tuned on the env's own starts (the humanoid is
  dropped from 0.1 m with straight knees), where it survived 40 of 40 sub-episodes of 200 steps (and 2000 of
  2000 in ``benchmarks/scripted_humanoid.py``).
* The x, y position is not observed; the balance cost does not depend on it, so its gain is zero.

It reads only the observation (``qpos[2:]`` and ``qvel`` lie at its start), so it also works on the
``MetaEpisode`` observation. The gain is computed once per process (~0.25 s) and shared.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np

from mamba_rl.envs.families.humanoid_dir.env import FRAME_SKIP, HumanoidDir, humanoid_model_path
from mamba_rl.envs.meta import MetaEpisode
from mamba_rl.envs.scripted import scripted_returns

KNEE_BEND = 0.2  # radians
HIP_FLEX = KNEE_BEND / 2
BALANCE_WEIGHT = 100.0
JOINT_WEIGHT = 3.0
VELOCITY_WEIGHT = 0.3
CONTROL_WEIGHT = 10.0
FINITE_DIFFERENCE_STEP = 1e-6
_QPOS_OBSERVED = slice(0, 22)  # qpos[2:] in the observation
_QVEL_OBSERVED = slice(22, 45)


class StandingController(NamedTuple):
    qpos: np.ndarray  # f64[24]: the standing pose (x = y = 0)
    ctrl: np.ndarray  # f64[17]: the controls that hold it
    gain: np.ndarray  # f64[17, 46]: ctrl = ctrl0 - gain @ (position deviation, velocity)
    ctrl_low: np.ndarray  # f64[17]
    ctrl_high: np.ndarray  # f64[17]


@functools.lru_cache(maxsize=1)
def _newton_humanoid_model():
    """(Gymnasium's humanoid.xml as an MjModel with the Newton solver at a tight tolerance, the mujoco module)."""
    import mujoco  # the [mujoco] extra

    model = mujoco.MjModel.from_xml_path(humanoid_model_path())  # the env's model file
    model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    model.opt.iterations = 100
    model.opt.tolerance = 1e-12
    return model, mujoco


def standing_pose(model, mujoco) -> tuple[np.ndarray, np.ndarray]:
    """(qpos f64[24], ctrl f64[17]): knees bent, the torso height and pitch solved for a static stand."""
    import scipy.optimize  # ~0.4 s to import: only when the standing pose is solved

    data = mujoco.MjData(model)
    bent = model.qpos0.copy()
    for side in ("left", "right"):
        bent[model.jnt_qposadr[model.joint(f"{side}_knee").id]] = -KNEE_BEND
        bent[model.jnt_qposadr[model.joint(f"{side}_hip_y").id]] = -HIP_FLEX

    def pose(height_and_pitch):
        qpos = bent.copy()
        qpos[2] += height_and_pitch[0]
        qpos[3:7] = (np.cos(height_and_pitch[1] / 2), 0.0, np.sin(height_and_pitch[1] / 2), 0.0)
        return qpos

    def root_residual(height_and_pitch):  # f64[2]: vertical force (per 100 N), pitch torque (per 10 Nm)
        data.qpos[:] = pose(height_and_pitch)
        data.qvel[:] = 0.0
        data.qacc[:] = 0.0
        mujoco.mj_inverse(model, data)
        return data.qfrc_inverse[[2, 4]] / np.array([100.0, 10.0])

    heights = np.linspace(-0.25, 0.1, 351)  # start from the height whose contacts best carry the weight
    start = heights[np.argmin([abs(root_residual((h, 0.0))[0]) for h in heights])]
    solution = scipy.optimize.least_squares(root_residual, (start, 0.0), xtol=1e-14, ftol=1e-14)
    qpos = pose(solution.x)
    root_residual(solution.x)
    moment = np.zeros((model.nu, model.nv))
    mujoco.mju_sparse2dense(moment, data.actuator_moment, data.moment_rownnz, data.moment_rowadr, data.moment_colind)
    ctrl = np.linalg.lstsq(moment.T, data.qfrc_inverse, rcond=None)[0]
    return qpos, ctrl


def linearize(model, mujoco, qpos, ctrl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A f64[46, 46], B f64[46, 17], balance Jacobian f64[2, 23]) of one env step around (qpos, rest, ctrl)."""
    nv, nu = model.nv, model.nu
    data = mujoco.MjData(model)

    def env_step(start_qpos, start_qvel, start_ctrl):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = start_qpos
        data.qvel[:] = start_qvel
        data.ctrl[:] = start_ctrl
        mujoco.mj_step(model, data, nstep=FRAME_SKIP)
        return data.qpos.copy(), data.qvel.copy()

    nominal_qpos, nominal_qvel = env_step(qpos, np.zeros(nv), ctrl)

    def deviation(next_qpos, next_qvel):  # f64[46]
        position = np.zeros(nv)
        mujoco.mj_differentiatePos(model, position, 1.0, nominal_qpos, next_qpos)
        return np.concatenate([position, next_qvel - nominal_qvel])

    eps = FINITE_DIFFERENCE_STEP
    a = np.zeros((2 * nv, 2 * nv))
    b = np.zeros((2 * nv, nu))
    for sign in (1.0, -1.0):
        for j in range(nv):
            tangent = np.zeros(nv)
            tangent[j] = sign * eps
            moved = qpos.copy()
            mujoco.mj_integratePos(model, moved, tangent, 1.0)
            a[:, j] += sign * deviation(*env_step(moved, np.zeros(nv), ctrl)) / (2 * eps)
            a[:, nv + j] += sign * deviation(*env_step(qpos, tangent, ctrl)) / (2 * eps)
        for k in range(nu):
            pushed = ctrl.copy()
            pushed[k] += sign * eps
            b[:, k] += sign * deviation(*env_step(qpos, np.zeros(nv), pushed)) / (2 * eps)

    mujoco.mj_resetData(model, data)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    com_jacobian = np.zeros((3, nv))
    mujoco.mj_jacSubtreeCom(model, data, com_jacobian, 1)  # body 1: the torso, root of the whole humanoid
    feet_jacobian = np.zeros((3, nv))
    for side in ("left", "right"):
        foot_jacobian = np.zeros((3, nv))
        mujoco.mj_jacBodyCom(model, data, foot_jacobian, None, model.body(f"{side}_foot").id)
        feet_jacobian += foot_jacobian / 2
    return a, b, (com_jacobian - feet_jacobian)[:2]


def lqr_gain(a: np.ndarray, b: np.ndarray, balance_jacobian: np.ndarray) -> np.ndarray:
    """f64[17, 46]: the discrete-time LQR gain; the x, y position (uncontrollable, unobserved) gets 0."""
    import scipy.linalg  # ~0.2 s to import: only when the gain is solved

    nv = a.shape[0] // 2
    cost = np.zeros_like(a)
    cost[:nv, :nv] = BALANCE_WEIGHT * balance_jacobian.T @ balance_jacobian
    cost[6:nv, 6:nv] += JOINT_WEIGHT * np.eye(nv - 6)
    cost[nv:, nv:] = VELOCITY_WEIGHT * np.eye(nv)
    control_cost = CONTROL_WEIGHT * np.eye(b.shape[1])
    kept = np.arange(2, 2 * nv)  # drop x, y: the dynamics do not depend on them
    a_kept, b_kept, cost_kept = a[np.ix_(kept, kept)], b[kept], cost[np.ix_(kept, kept)]
    riccati = scipy.linalg.solve_discrete_are(a_kept, b_kept, cost_kept, control_cost)
    gain = np.zeros((b.shape[1], 2 * nv))
    gain[:, kept] = np.linalg.solve(control_cost + b_kept.T @ riccati @ b_kept, b_kept.T @ riccati @ a_kept)
    return gain


@functools.lru_cache(maxsize=1)
def standing_controller() -> StandingController:
    """The standing pose, its controls and the LQR gain (computed once per process)."""
    model, mujoco = _newton_humanoid_model()
    qpos, ctrl = standing_pose(model, mujoco)
    a, b, balance_jacobian = linearize(model, mujoco, qpos, ctrl)
    low, high = model.actuator_ctrlrange.T.astype(np.float64)
    return StandingController(qpos, ctrl, lqr_gain(a, b, balance_jacobian), low, high)


class HumanoidReferencePolicy:
    """Call ``reset()`` at each new meta-episode (it has no memory), then ``act(obs)`` every step."""

    def __init__(self):
        self._model, self._mujoco = _newton_humanoid_model()  # for mj_differentiatePos (the joint layout)
        self.controller = standing_controller()
        self._qpos = np.zeros(self._model.nq)  # f64[24]: the observed pose with x = y = 0
        self._deviation = np.zeros(2 * self._model.nv)  # f64[46]
        self._ctrl_centre = (self.controller.ctrl_high + self.controller.ctrl_low) / 2
        self._ctrl_half_range = (self.controller.ctrl_high - self.controller.ctrl_low) / 2

    def reset(self) -> None:
        """Nothing to forget: the policy is a fixed feedback law."""

    def act(self, obs) -> np.ndarray:
        """f32[17] in [-1, 1] from a Humanoid-Dir observation (plain or MetaEpisode-augmented)."""
        obs = np.asarray(obs, dtype=np.float64)
        nv = self._model.nv
        self._qpos[2:] = obs[_QPOS_OBSERVED]
        # writes the position deviation into the first half of the state deviation (a contiguous view)
        self._mujoco.mj_differentiatePos(self._model, self._deviation[:nv], 1.0, self.controller.qpos, self._qpos)
        self._deviation[nv:] = obs[_QVEL_OBSERVED]
        ctrl = self.controller.ctrl - self.controller.gain @ self._deviation
        ctrl = np.clip(ctrl, self.controller.ctrl_low, self.controller.ctrl_high)
        return ((ctrl - self._ctrl_centre) / self._ctrl_half_range).astype(np.float32)


def reference_policy_returns(num_tasks: int = 20, seed: int = 12345) -> tuple[np.ndarray, np.ndarray]:
    """(returns f64[num_tasks, K], steps f64[num_tasks, K]) of the policy on held-out tasks drawn from ``seed``.

    ``steps`` counts the steps of each sub-episode (200 unless the humanoid fell).
    """
    env = MetaEpisode(HumanoidDir())
    try:
        return scripted_returns(env, HumanoidReferencePolicy(), num_tasks, seed)
    finally:
        env.close()
