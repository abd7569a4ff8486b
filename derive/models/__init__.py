"""Ready-made example systems. Each function returns an :class:`Example` (model + documented
example parameter values); nothing here is a silent default inside the toolkit."""
from ._example import Example
from .vector_space import pendulum, double_pendulum, pendulum_chain, spherical_pendulum, knife_edge, cart_pole, acrobot
from .lie_groups import free_rigid_body, heavy_top, underwater_vehicle, planar_body_in_fluid, rigid_body_se3
from .nonholonomic import (chaplygin_sled, rolling_disk, nonholonomic_particle, lc_circuit, lc_two_loops,
                           lotka_volterra)
from .planar_hamiltonian import (MelnikovExample, duffing_well, forced_pendulum, damped_potential,
                                 harmonic_oscillator, hamiltonian_perturbation)
from .delay import DelayExample, negative_feedback, hayes, delayed_oscillator, step_history
from .delay import NonlinearExample, hutchinson
from .time_dependent import driven_pendulum, kapitza_pendulum, moving_pivot_pendulum, turned_blade

__all__ = ["Example", "pendulum", "double_pendulum", "pendulum_chain", "spherical_pendulum",
           "knife_edge", "cart_pole", "acrobot",
           "chaplygin_sled", "rolling_disk", "nonholonomic_particle", "lc_circuit", "lc_two_loops", "lotka_volterra",
           "free_rigid_body", "heavy_top", "underwater_vehicle", "planar_body_in_fluid", "rigid_body_se3",
           "MelnikovExample", "duffing_well", "forced_pendulum", "damped_potential", "harmonic_oscillator",
           "hamiltonian_perturbation",
           "DelayExample", "negative_feedback", "hayes", "delayed_oscillator", "step_history",
           "NonlinearExample", "hutchinson",
           "driven_pendulum", "kapitza_pendulum", "moving_pivot_pendulum", "turned_blade"]
