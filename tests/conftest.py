"""Suite-wide setup.

SIGINT must be deliverable in the test process and its children. A shell that starts a command
in the background without job control (``cmd &`` in a script, some CI runners) starts it with
SIGINT ignored, and an ignored signal stays ignored across exec: every Ctrl-C test would then
fail (or, worse, test nothing). The test process installs Python's default handler, so the
processes the tests start get the default disposition at exec and install their own.
"""

import signal

signal.signal(signal.SIGINT, signal.default_int_handler)
