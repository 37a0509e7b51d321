"""What a user runs with the generated code, one module per command: generate (configuration ->
C files), verify (that code against the references), simulate (fly a mission or the estimation
run), evaluate (the paper's tables), campaign
(seeded robustness missions) and identify (a configuration from a flight log: identify the [fcu]
response, identify_payload the payload and [fcu] of the identification manoeuvre).

May import the generator, the host bindings (host), the simulation (sim) and the references; never
the development tools (devtools), which may import these workflows."""
