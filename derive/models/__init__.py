"""Ready-made example systems. Each function returns an :class:`Example` (model + documented
example parameter values); nothing here is a silent default inside the toolkit."""
from ._example import Example
from .vector_space import pendulum, double_pendulum, pendulum_chain, spherical_pendulum, knife_edge, cart_pole

__all__ = ["Example", "pendulum", "double_pendulum", "pendulum_chain", "spherical_pendulum",
           "knife_edge", "cart_pole"]
