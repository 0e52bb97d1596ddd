"""The paper's figures and trees, and the per-robot settings of the report's runs."""

from __future__ import annotations

__all__ = [
    "EXHAUSTIVE_FULL",
    "EXHAUSTIVE_QUICK",
    "MANIP_COARSE",
    "PAPER_DP_SECONDS",
    "PAPER_TABLE_II",
    "PAPER_TREES",
    "QUAD_FULL",
    "QUAD_QUICK",
    "QUICK_SECONDS",
    "ROBOTS",
]

#: The paper's decompositions (tables III-V; docs/spec.md section 6 for the quadcopter heuristic), by system and label.
#: The quadcopter "Pareto" row lists ``pi_T`` under both ``F_phi`` and ``F_theta``; a tree node has one
#: parent, so it is transcribed with ``pi_T`` under ``F_phi`` only (``F_theta`` still sees it through ``F_phi``).
PAPER_TREES: dict[str, dict[str, tuple[str, str]]] = {
    "biped": {
        "GA": (
            "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(l_r), pi_{F_r}(l_r, dz, pi_{tau_l}), pi_{F_l}(alpha_r, dx)]",
            "736",
        ),
        "MCTS": (
            "[pi_{tau_r}(l_r), pi_{tau_l}(theta, dtheta), pi_{F_r}(l_r, dz, pi_{tau_r}), pi_{F_l}(alpha_r, dx)]",
            "736",
        ),
        "Random": (
            "[pi_{tau_r}(theta, dtheta), pi_{tau_l}(alpha_r), pi_{F_r}(l_r, dz), pi_{F_l}(alpha_r, dx, pi_{tau_l})]",
            "736",
        ),
        "Heuristic": (
            "[pi_{F_r, F_l}(l_r, alpha_r, dx, dz), pi_{tau_r, tau_l}(l_r, alpha_r, dx, dz, theta, dtheta, pi_{F_r, F_l})]",
            "26,522,860",
        ),
    },
    "manipulator": {
        "GA": (
            "[pi_{tau_1}(theta_1, dtheta_1), pi_{tau_2}(theta_2, dtheta_2), pi_{tau_3}(theta_3, dtheta_3), pi_{tau_4}(theta_4, dtheta_4)]",
            "884",
        ),
        "MCTS": (
            "[pi_{tau_1, tau_2}(theta_1, dtheta_1, theta_2, dtheta_2), pi_{tau_3, tau_4}(theta_3, dtheta_3, theta_4, dtheta_4)]",
            "97,682",
        ),
        "Random": (
            "[pi_{tau_1}(theta_1, dtheta_3), pi_{tau_2}(theta_4, dtheta_2), pi_{tau_3}(theta_2, dtheta_4), pi_{tau_4}(theta_3, dtheta_1)]",
            "884",
        ),
    },
    "quadcopter": {
        "GA": (
            "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi}(z, dz, phi, dphi, dy, dtheta), pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{T, F_phi})]",
            "14,817,796",
        ),
        "MCTS": (
            "[pi_{F_psi}(psi, dpsi), pi_{T, F_phi, F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx)]",
            "42,707,812",
        ),
        "Pareto": (
            "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(z, dz, phi, dphi, dy, pi_{T}), pi_{F_theta}(z, dz, phi, dphi, dy, theta, dtheta, dx, pi_{F_phi})]",
            "14,263,214",
        ),
        "Heuristic": (
            "[pi_{F_psi}(psi, dpsi), pi_{T}(z, dz), pi_{F_phi}(phi, dphi, dy), pi_{F_theta}(theta, dtheta, dx)]",
            "2,352",
        ),
    },
}

#: The paper's table II: ``(err_lqr, policy compute time in s, unique decompositions)`` as printed.
PAPER_TABLE_II: dict[str, dict[str, tuple[str, str, str]]] = {
    "biped": {
        "ga": ("0.1018 ± 0", "7.35 ± 0", "33,785 ± 591"),
        "mcts": ("0.105 ± 0.008", "23 ± 20.7", "21,588 ± 448"),
        "random": ("0.217 ± 0.163", "23 ± 20.9", "29,625 ± 409"),
    },
    "manipulator": {
        "ga": ("0.0357 ± 0", "14.94 ± 0", "60,135 ± 2,604"),
        "mcts": ("0.087 ± 0.167", "821 ± 152", "19,993 ± 297"),
        "random": ("16.89 ± 22.27", "59.5 ± 36.6", "40,295 ± 545"),
    },
    "quadcopter": {
        "ga": ("(1.43 ± 0)e-16", "9534.5 ± 0", "169,408 ± 1,475"),
        "mcts": ("(1.08 ± 0.53)e-16", "-", "38,306 ± 2,832"),
        "random": ("(5.72 ± 3.36)e-18", "-", "75,176 ± 1,095"),
    },
}

#: The paper's policy compute times for the GA decompositions (MATLAB on an RTX 2080 Ti), in seconds.
PAPER_DP_SECONDS: dict[str, float] = {"biped": 7.35, "manipulator": 14.94, "quadcopter": 9534.0}

#: The three robots of the paper as ``(n, m)``, marked in Fig. 2.
ROBOTS: dict[str, tuple[int, int]] = {"biped": (6, 4), "manipulator": (8, 4), "quadcopter": (10, 4)}

QUICK_SECONDS: dict[str, float] = {"cartpole": 3.0, "biped": 8.0, "manipulator": 8.0, "quadcopter": 6.0}
"""Search budget per run in ``--quick`` (the full run uses the paper's, 300/600/1200 s; 10 s for others)."""

EXHAUSTIVE_QUICK = ("cartpole", "biped")
EXHAUSTIVE_FULL = ("cartpole", "biped", "manipulator", "quadcopter")

#: Coarse DP settings of the closed-loop studies (the coupled manipulator tree's 4-D nodes need them on a CPU).
MANIP_COARSE = {
    "num_points": [9, 9, 9, 9, 7, 7, 7, 7],
    "num_action_samples": [6, 4, 3, 2],
    "max_policy_iter": 100,
    "gtol": None,
}
#: The quadcopter's semi-Lagrangian DP: its cells are large against its speeds, so steps up to 50 ms.
#: The full run uses the paper's grids; --quick coarsens the Pareto tree's 8-D node to 50,625 points
#: (3 per position and angle, 5 per rate) and keeps the paper's grid on the smaller nodes.
QUAD_FULL = {"h_max": 0.05}
QUAD_QUICK = {"h_max": 0.05, "max_node_points": 80_000}
