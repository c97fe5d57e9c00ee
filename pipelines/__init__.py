"""One module per command a user runs (a make target: dataset, detector, rl, evaluation, paper, pipeline, docs, ...):
the wiring that parses argv, resolves paths and prints, calling the library (control, perception, data); the
library never imports a pipeline."""
