# Makes the repository's packages (protocol, firmware, boardsim) importable in tests
# run from a checkout, whether or not the package is installed.
import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, _here)
sys.path.insert(0, os.path.join(_here, "host"))  # boardsim, the board fakes
