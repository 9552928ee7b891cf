"""Simulators behind one :class:`~payloadstl.sim.backend.Backend` protocol."""
