"""What a developer of this project runs: the benchmarks against the anchor solvers (bench,
bench_mavlink, csrc/), mutation testing (mutate), the Cortex-M build and emulation (target/) and
the PX4 flag tables and build (px4_flags, px4_build).

May import the generator, host, sim and references; nothing imports it but cli.py's dispatch."""
