"""Tools around the generated code: benchmarks, the Cortex-M build and emulation, the evaluation."""
