# Makes the repository's packages (protocol, firmware, boardsim) importable in tests
# run from a checkout, whether or not the package is installed.
import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, _here)
sys.path.insert(0, os.path.join(_here, "host"))  # boardsim, the board fakes

# Several tests Ctrl-C a child (teach, emulate, a recorder) and check that it finalises.
# A process started in the background by a non-interactive shell (`make test &`, a CI
# wrapper, nohup) inherits SIGINT *ignored*, every child after it too, and Python then
# leaves it ignored: those children would never see the test's Ctrl-C. With a handler
# here, children start with SIGINT at its default, as from a terminal.
import signal  # noqa: E402

signal.signal(signal.SIGINT, signal.default_int_handler)
