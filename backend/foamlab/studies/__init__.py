"""Studies built on many runs of the engine: the work–precision study (:mod:`.accuracy`)."""
