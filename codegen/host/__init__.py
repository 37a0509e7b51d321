"""Host bindings: build the generated C with the project's strict flags and load it through cffi.
Imports nothing else of codegen."""
