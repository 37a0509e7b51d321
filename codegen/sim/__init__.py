"""Reference simulation: nonlinear plants (rigid, MuJoCo), sensors, faults, and the loops that fly
the generated code (through cffi, through the compiled PX4 module, over MAVLink).  May import the
generator, the host bindings and the references; not the workflows or devtools."""
