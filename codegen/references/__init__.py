"""Independent references for the tests and benchmarks: built from the configuration and the model,
never from the generator's tables, and solved by solvers the project did not write.  May import
the generator's configuration and model only."""
