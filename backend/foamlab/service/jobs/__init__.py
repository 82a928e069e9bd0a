"""Jobs: the manager (queue, dispatch, recovery), the executors and what a worker runs."""
