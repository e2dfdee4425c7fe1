"""The fleet's healthcheck: healthy once a replay's report is recent and frames were fused."""

import json
import os
import sys
import time
from pathlib import Path

report = Path(os.environ.get("FCOOPER_FLEET_DIR", "/var/lib/fcooper/fleet")) / "reports/latest.json"
max_age_s = float(os.environ.get("FCOOPER_FLEET_HEALTHY_AGE_S", "120"))
try:
    age = time.time() - report.stat().st_mtime
    frames = json.loads(report.read_text())["frames"]
except (OSError, ValueError, KeyError) as exc:
    sys.exit(f"no report yet: {exc}")
fused = sum(1 for f in frames if f.get("fused"))
if age > max_age_s or fused == 0:
    sys.exit(f"report {age:.0f} s old, {fused} frames fused")
print(f"report {age:.0f} s old, {fused} of {len(frames)} frames fused")
