# The emulator's entry point under MicroPython (hybridctl emulate --runtime micropython):
# the emulator core (boardsim/core.py) in real time, linked over stdin/stdout to the
# CPython launcher, which owns the pseudo-terminal. Control replies go to stderr as
# "CTL <text>" lines. argv: repo root, then options as key=value (ids=1,2 model=30
# storage=DIR).
import sys

root = sys.argv[1] if len(sys.argv) > 1 else "."
sys.path.insert(0, root)
sys.path.insert(0, root + "/host")

from boardsim.core import EmulatedBoard  # noqa: E402
from boardsim.stdio_link import StdioLink  # noqa: E402
from firmware.storage import FileStorage  # noqa: E402

opts = {}
for a in sys.argv[2:]:
    k, _, v = a.partition("=")
    opts[k] = v


def reply(text):
    sys.stderr.write("CTL %s\n" % text)


link = StdioLink(None)
emu = EmulatedBoard(
    link,
    [int(i) for i in opts.get("ids", "1,2").split(",")],
    int(opts.get("model", "30")),
    FileStorage(opts["storage"]) if "storage" in opts else None,
    "emu-micropython",
)
emu.on_alloc_result = lambda text: reply("alloc_check " + text)
link.on_control = lambda text: reply("reply " + emu.control(text))
reply("clock0 %d" % emu.clock.zero_wall_us)
emu.run(lambda: not link.closed)
