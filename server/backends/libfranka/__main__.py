"""``python -m vilc.server.backends.libfranka gripper-worker PACKAGE IP``: the Franka Hand's worker process."""

import sys

from vilc.server.backends.libfranka.gripper import gripper_worker

if len(sys.argv) == 4 and sys.argv[1] == "gripper-worker":
    sys.exit(gripper_worker(sys.argv[2], sys.argv[3]))
print("usage: python -m vilc.server.backends.libfranka gripper-worker pylibfranka|panda-python ROBOT_IP",
      file=sys.stderr)
sys.exit(2)
