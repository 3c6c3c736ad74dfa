# The daemon's configuration, mounted read-only at /etc/actseg/actseg.toml. It is deploy/docker/actseg.toml
# (binds 0.0.0.0 inside the pod; deploy/config/actseg.toml explains every key); tests/deploy/test_deploy.py checks
# that the keys stay the same. Changing it here takes effect on the next pod restart
# (kubectl rollout restart statefulset/actseg).
apiVersion: v1
kind: ConfigMap
metadata:
  name: actseg-config
  labels:
    app.kubernetes.io/name: actseg
    app.kubernetes.io/component: daemon
data:
  actseg.toml: |
    # --- Sockets ----------------------------------------------------------------------------------------------
    # ZeroMQ endpoints, on every interface of the container: who may reach them is decided outside it (published
    # ports, the pod network and its NetworkPolicies). Not encrypted or authenticated by this file.
    ingest = "tcp://0.0.0.0:5555"   # ROUTER: rigs open streams, send frames and heartbeats, get acks and errors
    publish = "tcp://0.0.0.0:5556"  # PUB: per-frame updates and boundary events; the topic is the stream id
    control = "tcp://0.0.0.0:5557"  # ROUTER: status, list of streams, snapshot for subscribers that join late

    # Prometheus text format on http://METRICS_BIND:METRICS_PORT/metrics (also the health check of the container
    # images and the Kubernetes probes). 0 turns the endpoint off.
    metrics_bind = "0.0.0.0"
    metrics_port = 9108

    # --- Persistence ------------------------------------------------------------------------------------------
    # Per-stream checkpoints of the complete filter state live here (written atomically: temp file, fsync,
    # rename). After a crash or restart every stream is restored from its latest checkpoint.
    state_dir = "/var/lib/actseg"

    # Archive every stream's incoming frames (with the source's counters and timestamps) as session files that
    # `actseg replay` plays back. Left out: no recording.
    # record_dir = "/var/lib/actseg/recordings"

    # A stream is checkpointed when either bound is reached, whichever comes first (600 frames = 5 s at 120 Hz).
    # Frames after the last checkpoint are the ones a rig keeps and re-sends after a daemon restart.
    [checkpoint]
    every_frames = 600
    every_seconds = 5.0

    # --- Default model ----------------------------------------------------------------------------------------
    # Used for every setting a rig's open-stream message leaves out (the same names and meanings as the model
    # options of `actseg segment` and `actseg replay`). The defaults suit joint angles in radians at 120 Hz.
    [model]
    # Left out (as here), a stream that names no model setting starts on its granularity's preset at the analysis
    # rate and calibrates itself on its own frames (protocol/SPEC.md, "Self-calibration"). Setting any of order ..
    # hazard here gives every stream fixed settings instead: these, and the paper's priors for the rest.
    # order = 3                        # degree of the polynomial mean of each segment
    # noise_sd = 0.05                  # observation noise standard deviation per analysis frame, radians
    # coef_var = 160.0                 # prior variance of the polynomial coefficients, relative to the noise
    # nu = 32                          # Wishart degrees of freedom; left out = the model's default (dims + 2)
    # hazard = 0.0333                  # P(a segment ends after an analysis frame); left out = analysis dt / 1 s
    # lag = 45                         # analysis frames the published q looks back; left out = lag_s of them
    max_hypotheses = 192               # run-length hypotheses kept per stream (pruned by weight)
    analysis_fps = 30.0                # streams are analysed at about this rate (block means of m frames); 0: every frame
    lag_s = 1.5                        # seconds of analysis time the published boundary probabilities look back
    granularity = "movements"          # what a segment is for a stream that names none: "movements" or "activities"
    calibrate = "auto"                 # "auto": streams without model settings calibrate themselves; "never"

    # Self-calibrating streams fit their priors in worker processes at the lowest CPU priority.
    [calibration]
    workers = 1                        # worker processes (fits queue when all are busy)
    timeout_s = 60.0                   # a fit not back by then counts as failed; the stream keeps its settings
    max_hold_s = 2.0                   # a stream holds its frames at most this long for a late fit, then goes on

    # --- Limits -----------------------------------------------------------------------------------------------
    # Anything beyond these is answered with an error, counted in the metrics, and never reaches the engine.
    # They can only tighten the wire protocol's own limits (protocol/limits.py: e.g. at most 512 dims, 4096 frames
    # per batch, lag 1024, 4 MiB per message; stream ids and channel names are fixed at 64 characters there).
    [limits]
    max_streams = 256                  # concurrently open streams
    max_dims = 512                     # values per frame (L)
    max_batch_frames = 4096            # frames in one frames message
    max_message_bytes = 4194304        # whole ZeroMQ message (also set as ZMQ_MAXMSGSIZE on the ingest socket)
    max_lag = 1024                     # largest lag a rig may ask for (8.5 s at 120 Hz)
    max_hypotheses = 4096              # largest max_hypotheses a rig may ask for (memory and CPU per stream)
    publish_hwm = 10000                # PUB send high-water mark: a slow subscriber loses messages, not ingest
    publish_buffer_bytes = 67108864     # ... and the bytes queued per subscriber: the mark is at most this / 64 KiB (the largest message)
    stream_idle_timeout = 60.0         # seconds without frames or heartbeats before a stream is closed
    # max_engine_bytes = 0               # engine memory of all streams together; 0: half the memory the daemon may use
                                       # (the cgroup/container limit, else physical memory); also bounds the restore
    peer_share = 0.5                   # one peer (Curve key, else source IP) holds at most this share of the
                                       # streams and of max_engine_bytes
    # quota_local_peers = false          # peer_share also for loopback/ipc peers without Curve (all one host)
    control_rate = 200.0               # control requests per second per peer (beyond: OVERLOADED); 0: no limit
    # max_connections = 0                # connections held at once; 0: half the file descriptors left at start-up
    handshake_timeout = 10.0           # seconds a connection may take to finish its ZMTP/Curve handshake

    # --- Boundary events --------------------------------------------------------------------------------------
    # "detector" (default): events open early, are revised under one id and settle at the stream's lag;
    # "threshold": frame t-D is announced when q_t(D) >= threshold. keep_recent: events kept per stream for snapshots.
    [events]
    policy = "detector"
    threshold = 0.5
    keep_recent = 256

    # --- Daemon heartbeat -------------------------------------------------------------------------------------
    # Seconds between daemon_heartbeat messages on the publish socket (topic "$daemon"); subscribers use them to
    # see a live daemon when no stream is open.
    [heartbeat]
    interval = 1.0

    # --- Engine threads ---------------------------------------------------------------------------------------
    # Streams run their engines in parallel on this many threads (the compiled kernel releases the GIL; each stream
    # stays on one thread). 0: one per CPU the daemon may use (its affinity mask, e.g. a container's cpuset).
    [engine]
    workers = 0

    # --- Shutdown ---------------------------------------------------------------------------------------------
    # On SIGTERM the daemon stops intake, drains queued frames for at most drain_timeout seconds, writes a final
    # checkpoint and exits 0. Keep it well below systemd's TimeoutStopSec (30 s) and Kubernetes'
    # terminationGracePeriodSeconds (30 s).
    [shutdown]
    drain_timeout = 10.0

    # --- Logging ----------------------------------------------------------------------------------------------
    # One JSON object per line on stderr (journald and container runtimes collect it from there).
    [log]
    level = "info"                     # debug, info, warning, error

    # --- Shards -----------------------------------------------------------------------------------------------
    # One daemon per container or pod: [shards] count stays 1 here; more shards are more replicas
    # (deploy/README.md, "Scaling").
