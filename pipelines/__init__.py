"""One module per stage a user runs (scene demo, dataset, detector, rl, evaluation): the only
code that parses argv, seeds global RNGs or creates directories."""
