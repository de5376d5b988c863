"""Every size, count and magnitude limit a vilc message must respect, in one place.

The server refuses a request beyond one of these limits with the field and the limit's value (the
codec for bytes, the validators for counts and values); a client may check against the same numbers
before it sends. A limit here is a bound on what is *sane*, not on what is safe: the safety layer
still clips what passes (torque, stiffness, velocity). Raise one only with a reason.
"""

from __future__ import annotations

# ----------------------------------------------------------------------------- bytes per message
#: the largest encoded message accepted per top-level type [bytes] (see vilc.protocol.codec.MAX_SIZE).
#: A skill request carries whole trajectories (10 min at 100 Hz is about 0.5 MB); a stream target is small.
MAX_BYTES_SKILL_COMMAND = 32 << 20
MAX_BYTES_STREAM_TARGET = 4 << 10
MAX_BYTES_HISTORY_REQUEST = 1 << 10
MAX_BYTES_SIM_REQUEST = 1 << 20
MAX_BYTES_ROBOT_REQUEST = 4 << 10
MAX_BYTES_MODEL = 64 << 20
#: any other top-level message (replies, state): generous, they come from a vilc server
MAX_BYTES_DEFAULT = 1 << 20

# ----------------------------------------------------------------------------- integer widths
UINT32_MAX = (1 << 32) - 1
UINT64_MAX = (1 << 64) - 1
#: a sender that jumps its seq by more than this is credited with this many superseded messages at
#: most: the counter counts messages that can have existed (one stream thread takes a message every
#: 0.2 ms), not what a hostile sequence number claims
MAX_SUPERSEDED_PER_GAP = 1 << 16

# ----------------------------------------------------------------------------- counts and lengths
#: a skill's name and a body/camera/frame name [characters]
MAX_NAME_CHARS = 256
#: termination items in one skill, composition nodes included (each is evaluated every tick)
MAX_TERMINATION_ITEMS = 64
#: nesting depth of any/all compositions
MAX_TERMINATION_DEPTH = 8
#: virtual-wall boxes in one skill (checked every tick, link origins included)
MAX_WALLS = 8
#: samples of a pose playback (10 min at 1 kHz)
MAX_PLAYBACK_SAMPLES = 600_000
#: layers of a learned impedance model, and units per layer (its evaluation runs inside the tick)
MAX_MODEL_LAYERS = 8
MAX_MODEL_UNITS = 512
#: a lockstep step, in ticks (1000 s of simulated time)
MAX_STEP_TICKS = 1_000_000
#: stream messages a lockstep step may wait for
MAX_STEP_SYNC = 64
#: lockstep steps queued and not started, and simulator/robot operations queued for the loop thread
#: (each runs between two ticks); more are refused as busy
MAX_PENDING_STEPS = 64
MAX_LOOP_COMMANDS = 256
#: senders whose last sequence number the server remembers (least recently heard forgotten first)
MAX_STREAM_SENDERS = 1024
#: distinct refusal reasons the stream-notice limiter remembers
MAX_NOTICE_KEYS = 256

# ----------------------------------------------------------------------------- magnitudes
#: any duration a request gives [s] (a skill, a wrench, a timeout)
MAX_DURATION_S = 3600.0
#: any position a request gives, from the base frame's origin [m] (the Panda reaches 0.855 m)
MAX_POSITION_M = 3.0
#: a simulated external wrench: the norm of its force [N] and of its torque [Nm]; a person pushing
#: hard stays below 300 N, and far beyond this MuJoCo's integration blows up
MAX_WRENCH_FORCE_N = 1000.0
MAX_WRENCH_TORQUE_NM = 100.0
#: a streamed or fed-forward twist: Franka's Cartesian velocity limits [m/s, rad/s]
MAX_LINEAR_VELOCITY = 1.7
MAX_ANGULAR_VELOCITY = 2.5
#: the Franka Hand: fastest finger opening speed [m/s] and largest grasp force [N]
MAX_GRIPPER_SPEED = 0.2
#: the slowest finger speed [m/s]: a whole stroke (8 cm) within 16 s, inside the gripper's 30 s timeout
#: (a speed of 5e-324 m/s held the gripper, and refused every other gripper command, for 30 s)
MIN_GRIPPER_SPEED = 0.005
MAX_GRIPPER_FORCE = 140.0
#: any stiffness, damping or inertia value [N/m, Nm/rad, Ns/m, Nms/rad, kg]: far above every safety bound
#: (which clips what passes), so that only absurd numbers are refused
MAX_IMPEDANCE = 1e6
#: a pose offset on a running playback's desired position, per axis [m] (VICES's offset: a press of a
#: few cm of stiffness travel, never a new trajectory)
MAX_POSE_OFFSET_M = 0.05
#: a recorded trajectory's sample rate [Hz]
MAX_RATE_HZ = 10_000.0
#: a rendered picture's side [pixels]
MIN_RENDER_PIXELS = 16
MAX_RENDER_PIXELS = 4096
#: pictures in progress at once (each waits for the one render worker); more are refused as busy
MAX_PENDING_RENDERS = 4
