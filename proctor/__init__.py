"""The application layer: the command line, the serial topology (`proctor train`), experiments,
benchmarks and plots. It uses both layers below it (`services/` and `common/`); neither imports it."""
