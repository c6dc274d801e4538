"""Flying the flight code in simulated time: scenario files (the ``*.toml`` beside this file are
the built-ins), the closed-loop runner and its vehicle link, Monte Carlo campaigns, and the
pre-flight mission check that ``slung check`` and ``slung fly`` share."""
