"""Reference simulation: nonlinear plant, sensors, and the runs that drive the generated code."""
