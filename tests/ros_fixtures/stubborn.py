"""Not a ROS node: ignores SIGINT and SIGTERM and starts a child that does too, so the launcher's
escalation to SIGKILL and its process-group cleanup can be tested."""
import signal
import subprocess
import sys
import time

signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
if "--child" not in sys.argv:
    child = subprocess.Popen([sys.executable, __file__, "--child"])
    print(f"stubborn started child pid {child.pid}", flush=True)
print("stubborn ready", flush=True)
while True:
    time.sleep(0.1)
