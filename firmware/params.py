# Board parameters: typed, bounded, persisted atomically (write a new file, then rename).
# All integers, in the units their names carry (the loop works in fixed point).
# (name, type, min, max, default); type 0 int, 1 bool, 2 enum (PROTOCOL.md PARAM_VALUE)

P_INT = 0
P_BOOL = 1
P_ENUM = 2

TABLE = (
    ("loop_hz", P_INT, 100, 1000, 500),
    ("state_hz", P_INT, 10, 200, 50),
    ("servo1_id", P_INT, 0, 252, 1),
    ("servo2_id", P_INT, 0, 252, 2),
    ("servo_baud", P_INT, 57600, 4000000, 1000000),
    ("servo1_dir", P_INT, -1, 1, 1),  # +1: positive ticks pull the tendon
    ("servo2_dir", P_INT, -1, 1, 1),
    ("pulley_radius_um", P_INT, 1000, 50000, 10000),
    ("zero1_ticks", P_INT, -1000000, 1000000, 2048),  # servo position where tendon 1 length is 0
    ("zero2_ticks", P_INT, -1000000, 1000000, 2048),
    ("kp_q10", P_INT, 0, 10000, 200),  # actuator units per um of error, x 1024
    ("kd_q16", P_INT, 0, 10000, 400),  # actuator units per um/s of error rate, x 65536
    ("out_limit", P_INT, 0, 2047, 600),  # |actuator command| limit (Goal PWM units, or mA)
    # 0 Goal PWM (every model), 1 Goal Current (MX-64/106, X), 2 Goal Position in current-based
    # position mode at out_limit of current: the servo's own position loop, what the platform's
    # code ran (mode 5, Current Limit 100; ../shared/reference/platform.md)
    ("output", P_ENUM, 0, 2, 0),
    ("tendon1_min_um", P_INT, -200000, 200000, -5000),
    ("tendon1_max_um", P_INT, -200000, 200000, 60000),
    ("tendon2_min_um", P_INT, -200000, 200000, -5000),
    ("tendon2_max_um", P_INT, -200000, 200000, 60000),
    ("ramp_um_s", P_INT, 100, 200000, 20000),  # button ramp rate
    ("debounce_ms", P_INT, 1, 200, 20),
    ("ref_timeout_ms", P_INT, 10, 5000, 100),
    ("host_timeout_ms", P_INT, 50, 60000, 500),
    ("safe_action", P_ENUM, 0, 1, 0),  # 0 hold, 1 relax to neutral
    ("neutral1_um", P_INT, -200000, 200000, 0),
    ("neutral2_um", P_INT, -200000, 200000, 0),
    ("relax_um_s", P_INT, 100, 200000, 10000),
    ("bus_timeout_limit", P_INT, 1, 1000, 5),  # consecutive timeouts before FAULT
    ("wdt_ms", P_INT, 0, 8000, 2000),  # machine.WDT timeout, 0 off (RP2040 max 8388 ms)
    ("stall_ms", P_INT, 5, 5000, 50),  # a loop period this late with torque on is a FAULT
)

N = len(TABLE)
_INDEX = {}
for _i, _row in enumerate(TABLE):
    _INDEX[_row[0]] = _i
FILE = "params.txt"


def index(name):
    return _INDEX[name]


class Params:
    """Values in a list indexed by parameter id (the loop reads them without allocating)."""

    def __init__(self, storage=None):
        self.v = [row[4] for row in TABLE]
        self.storage = storage
        self.dirty = False
        self.load_error = None

    def get(self, name):
        return self.v[_INDEX[name]]

    def check(self, pid, value):
        """None if value may be set, else (nack code, detail, text)."""
        if pid < 0 or pid >= N:
            return (3, pid, "no parameter %d (0..%d)" % (pid, N - 1))
        name, _t, lo, hi, _d = TABLE[pid]
        if value < lo:
            return (4, lo, "%s = %d below its minimum %d" % (name, value, lo))
        if value > hi:
            return (4, hi, "%s = %d above its maximum %d" % (name, value, hi))
        if name in ("servo1_dir", "servo2_dir") and value == 0:
            return (4, 1, "%s must be -1 or 1" % name)
        return None

    def set(self, pid, value):
        err = self.check(pid, value)
        if err is None:
            if self.v[pid] != value:
                self.dirty = True
            self.v[pid] = value
        return err

    # ---- persistence: one "name=value" line per parameter ------------------------------

    def dumps(self):
        return "".join("%s=%d\n" % (TABLE[i][0], self.v[i]) for i in range(N))

    def loads(self, text):
        """Apply a saved file; unknown names or values out of bounds are skipped (and reported)."""
        bad = []
        for line in text.split("\n"):
            line = line.strip()
            if not line or "=" not in line:
                continue
            name, _, val = line.partition("=")
            i = _INDEX.get(name)
            try:
                value = int(val)
            except ValueError:
                bad.append(name)
                continue
            if i is None or self.check(i, value) is not None:
                bad.append(name)
                continue
            self.v[i] = value
        return bad

    def save(self):
        """Atomic (storage.FileStorage): the old file stays whole until the new one is complete."""
        self.storage.write_atomic(FILE, self.dumps())
        self.dirty = False
        return N

    def load(self):
        if self.storage is None:
            return
        text = self.storage.read(FILE)
        if text is None:
            return
        bad = self.loads(text)
        if bad:
            self.load_error = "ignored saved values of: " + ", ".join(bad)
