"""What a ct_hinf run says about its certificate: the L2-gain ratio (17) and the certified share.

Both from the bag: s and tau_ro from the controller's internals, (q, q') from the link
states the controller was given at the same stamps (``RunSeries.controller_view``: /joint_states,
what the drives reported), s' as the central difference of the recorded s (consistent
with the 1 ms samples), P, gamma, H, R from the stored certificate the run used.

What the check covers: w is the residual of the s-dynamics (8) in the controller's own signals,
w = N^(q) s' + Cn^(q, q') s - tau_ro, so everything that drives s besides the robust term enters it:
model error, the gearbox friction the model lacks, the encoders' quantization and noise, the
velocity estimate's lag, the command delay. The certificate's dissipation inequality holds for any w
while the state stays in the certified region (the certified share says how much of the run did);
the ratio measured on a run says whether it held there. It does not say w is small: a practical
run's w is larger than an ideal run's, and its z energy with it.
"""

from __future__ import annotations

import numpy as np

from fjrc_controller.experiment.series import RunSeries
from fjrc_controller.synthesis.check import holds_18
from fjrc_controller.synthesis.inputs import default_parameter_files, load_configured_certificate
from fjrc_controller.synthesis.l2_gain import disturbance, l2_gain_check
from fjrc_msgs_bridge.parameters import load_parameter_files
from fjrc_sim.robot import FlexibleJointRobot


def certificate_metrics(run: RunSeries, robot: FlexibleJointRobot) -> dict[str, float | None]:
    if "s" not in run.internals or "tau_ro" not in run.internals or run.internals_t_s.size < 3:
        return {"l2_gain_ratio": None, "certified_fraction": None}
    certificate = load_configured_certificate(load_parameter_files(default_parameter_files(), "fjrc_controller"))
    t = run.internals_t_s
    state_t, state_q, state_v = run.controller_view()
    index = {round(stamp * 1e9): i for i, stamp in enumerate(state_t)}
    rows = np.array([index.get(round(stamp * 1e9), -1) for stamp in t])
    keep = rows >= 0
    t, rows = t[keep], rows[keep]
    if t.size < 3:  # too few internals share a stamp with a recorded state (a recorder that fell behind)
        return {"l2_gain_ratio": None, "certified_fraction": None}
    s = run.internals["s"][keep]
    tau_ro = run.internals["tau_ro"][keep]
    q, v = state_q[rows], state_v[rows]
    s_dot = np.gradient(s, t, axis=0)
    w = disturbance(robot, q, v, s, s_dot, tau_ro)
    check = l2_gain_check(t, s, w, tau_ro, certificate.P, certificate.gamma, certificate.H, certificate.R)
    n_matrix = np.array([robot.mass_matrix(qk) for qk in q]) + np.diag(robot.reflected_inertia_kg_m2)
    cn_matrix = np.array([robot.coriolis_matrix(qk, vk) for qk, vk in zip(q, v)]) + np.diag(
        robot.motor_damping_nm_s_per_rad
    )
    certified = holds_18(certificate, n_matrix, cn_matrix)
    return {
        "l2_gain_ratio": check.ratio,
        "l2_z_energy": check.z_energy,
        "l2_w_energy": check.w_energy,
        "l2_initial_storage": check.initial_storage,
        "certified_fraction": float(np.mean(certified)),
        "certificate_gamma": float(certificate.gamma),
    }
