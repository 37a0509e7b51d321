"""Code generator for a UAV with a cable-suspended payload: model, Kalman filter, MPC, planner."""
__version__ = "0.1.0"
