"""What the platform gives the runtime: clocks (CLOCK_MONOTONIC absolute sleeps) and what the OS grants (SCHED_FIFO, affinity, mlockall), with a warning where it does not."""
