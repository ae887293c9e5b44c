"""The lean step's compiled substeps: robosuite's OSC_POSE update and run_controller in numba, with
MuJoCo's `mj_step1`/`mj_step2`, `mj_jacSite` and `mj_fullM` called from compiled code.

Everything here takes plain arrays and MuJoCo pointers (`LeanStep` owns them); the float operations
follow robosuite's, in its order, so that the lean step stays bit for bit robosuite's.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numba
import numpy as np
from llvmlite import binding
from numba import types
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error

from evo_aor.sim.numpy_blas import numpy_dot

# MuJoCo's own functions, called from the compiled substeps by name (the library its Python bindings loaded),
# pointers passed as integers. Called this way MuJoCo's errors are not turned into Python exceptions: an
# mjERROR in mj_step1/mj_step2 (none arises for a valid model short of memory exhaustion) ends the process.
binding.load_library_permanently(next(Path(mujoco.__file__).parent.glob("libmujoco.so*")).as_posix())
_mj_jacSite = types.ExternalFunction(
    "mj_jacSite", types.void(types.uintp, types.uintp, types.uintp, types.uintp, types.intc)
)
_mj_fullM = types.ExternalFunction("mj_fullM", types.void(types.uintp, types.uintp, types.uintp))
_mj_step1 = types.ExternalFunction("mj_step1", types.void(types.uintp, types.uintp))
_mj_step2 = types.ExternalFunction("mj_step2", types.void(types.uintp, types.uintp))


@numba.njit(cache=True)
def osc_substeps(
    count, model, data, site, jacp, jacr, full_mass, qM, site_xpos, site_xmat, qpos, qvel, dofs, qpos_index,
    centre_jacp, centre_jacr, qfrc_bias,
    ref_pos, ref_ori, ref_vel_pos, ref_vel_ori, J_full, J_pos, J_ori, joint_pos, joint_vel, mass,
    desired_pos, desired_ori, kp, kd, initial_joint, low, high, actuators, ctrl,
):  # fmt: skip
    """`count` whole substeps: mj_step1, the arm's torques, mj_step2."""
    for _ in range(count):
        _mj_step1(model, data)
        osc_torques(
            True, model, data, site, jacp, jacr, full_mass, qM, site_xpos, site_xmat, qpos, qvel, dofs, qpos_index,
            centre_jacp, centre_jacr, qfrc_bias, ref_pos, ref_ori, ref_vel_pos, ref_vel_ori, J_full, J_pos, J_ori,
            joint_pos, joint_vel, mass, desired_pos, desired_ori, kp, kd, initial_joint, low, high, actuators, ctrl,
        )  # fmt: skip
        _mj_step2(model, data)


@numba.njit(cache=True)
def osc_torques(
    gather, model, data, site, jacp, jacr, full_mass, qM, site_xpos, site_xmat, qpos, qvel, dofs, qpos_index,
    centre_jacp, centre_jacr, qfrc_bias,
    ref_pos, ref_ori, ref_vel_pos, ref_vel_ori, J_full, J_pos, J_ori, joint_pos, joint_vel, mass,
    desired_pos, desired_ori, kp, kd, initial_joint, low, high, actuators, ctrl,
):  # fmt: skip
    """robosuite's controller update when `gather` (its fancy-indexed copies, its site velocities), then its
    run_controller: PD force and torque on the pose error, the operational-space matrices, decoupled wrench,
    Jacobian transpose plus gravity compensation plus nullspace posture, clipped as robot.control clips."""
    if gather:
        _mj_jacSite(model, data, jacp.ctypes.data, jacr.ctypes.data, site)
        _mj_fullM(model, full_mass.ctypes.data, qM.ctypes.data)
        for r in range(3):
            ref_pos[r] = site_xpos[site, r]
            for c in range(3):
                ref_ori[r, c] = site_xmat[site, 3 * r + c]
        for j in range(dofs.size):
            dof = dofs[j]
            for r in range(3):
                J_pos[r, j] = J_full[r, j] = jacp[r, dof]
                J_ori[r, j] = J_full[3 + r, j] = jacr[r, dof]
            joint_pos[j] = qpos[qpos_index[j]]
            joint_vel[j] = qvel[dof]
            for k in range(dofs.size):
                mass[j, k] = full_mass[dof, dofs[k]]
        ref_vel_pos[:] = numpy_dot(jacp, qvel)
        ref_vel_ori[:] = numpy_dot(jacr, qvel)
    base_vel_pos, base_vel_ori = numpy_dot(centre_jacp, qvel), numpy_dot(centre_jacr, qvel)
    ori_error = orientation_error(desired_ori, ref_ori)
    force, torque = np.empty(3), np.empty(3)
    for i in range(3):
        force[i] = (desired_pos[i] - ref_pos[i]) * kp[i] + -(ref_vel_pos[i] - base_vel_pos[i]) * kd[i]
        torque[i] = ori_error[i] * kp[3 + i] + -(ref_vel_ori[i] - base_vel_ori[i]) * kd[3 + i]
    _, lambda_pos, lambda_ori, nullspace = opspace_matrices(mass, J_full, J_pos, J_ori)
    wrench = np.concatenate((numpy_dot(lambda_pos, force), numpy_dot(lambda_ori, torque)))
    torques = numpy_dot(J_full.T, wrench)
    posture = nullspace_torques(mass, nullspace, initial_joint, joint_pos, joint_vel)
    for i in range(dofs.size):
        command = (torques[i] + qfrc_bias[dofs[i]]) + posture[i]
        if command < low[i]:  # np.clip, NaN kept
            command = low[i]
        elif command > high[i]:
            command = high[i]
        ctrl[actuators[i]] = command


@numba.njit(cache=True)
def compiled_products(site_jacobian, velocity, inertia, force, jacobian, wrench):
    """The matrix-vector products of the substep, taken as it takes them (for the lean step's BLAS check)."""
    return numpy_dot(site_jacobian, velocity), numpy_dot(inertia, force), numpy_dot(jacobian.T, wrench)
