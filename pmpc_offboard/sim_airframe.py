"""The nominal model's parameters (``QuadrotorParams``) of the built-in simulator's airframe."""

from __future__ import annotations

from pmpc_offboard.algorithm.quadrotor import QuadrotorParams
from sim_bridge.core.simulation import Simulation


def nominal_params_of(sim: Simulation) -> QuadrotorParams:
    """Return the model parameters of the unchanged airframe (before any scenario event)."""
    af = sim.airframe
    return QuadrotorParams(
        mass_kg=af.mass_kg,
        inertia_kg_m2=af.inertia_kg_m2,
        rotor_inertia_kg_m2=af.rotor_inertia_kg_m2,
        arm_length_m=af.arm_length_m,
        gravity_m_s2=af.gravity_m_s2,
        thrust_min_n=4.0 * af.k_thrust * af.omega_min_rad_s**2,
        thrust_max_n=4.0 * af.k_thrust * af.omega_max_rad_s**2,
    )
