"""Time integrators: one interface, ``step(model, state_in, state_out, control, dt)``."""
