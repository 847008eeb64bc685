"""Independent reference simulators for tests and robustness studies: written from the equations, sharing no code with
the library's models."""
