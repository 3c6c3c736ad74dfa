"""The pipeline alone, in one process: Pipeline.drain over real ipc sockets, K streams x T ticks of one frame of
30 angles each (daemon defaults at 120 Hz: decimation 4, R 192), the first 40 ticks untimed. Prints the CPU time
per message spent in drain and, where the daemon has them, the per-stage figures (actseg_stage_*).

    OMP_NUM_THREADS=1 .venv/bin/python bench/results/lean_path_2026-12-24_harness.py 200 200 [prof]

Run against main's code with PYTHONPATH pointing at a directory whose `actseg` is a checkout of main."""
import sys, time, os, cProfile, pstats, tempfile
import numpy as np, zmq
sys.path.insert(0, os.getcwd())
from actseg.protocol import Open, encode, REPLY, decode
from actseg.protocol.codec import encode_frames
from actseg.service.daemon.config import config_from_dict
from actseg.service.daemon.pipeline import Pipeline

K = int(sys.argv[1]) if len(sys.argv) > 1 else 100
T = int(sys.argv[2]) if len(sys.argv) > 2 else 240
PROF = len(sys.argv) > 3 and sys.argv[3] == "prof"
L = 30
tmp = tempfile.mkdtemp()
ctx = zmq.Context()
router = ctx.socket(zmq.ROUTER); router.setsockopt(zmq.RCVHWM, 0); router.bind(f"ipc://{tmp}/in")
pub = ctx.socket(zmq.PUB); pub.setsockopt(zmq.SNDHWM, 0); pub.bind(f"ipc://{tmp}/pub")
sub = ctx.socket(zmq.SUB); sub.setsockopt(zmq.RCVHWM, 0); sub.setsockopt(zmq.SUBSCRIBE, b""); sub.connect(f"ipc://{tmp}/pub")
dealer = ctx.socket(zmq.DEALER); dealer.setsockopt(zmq.SNDHWM, 0); dealer.setsockopt(zmq.RCVHWM, 0); dealer.connect(f"ipc://{tmp}/in")
cfg = config_from_dict({"limits": {"max_streams": 1024, "stream_idle_timeout": 0.0}, "log": {"level": "warning"}})
p = Pipeline(cfg)
p.ingest_raw, p.pub_raw = router, pub
rng = np.random.default_rng(0)
for k in range(K):
    dealer.send(encode(Open(f"s{k}", L, 1 / 120, lag=30, max_hypotheses=192, order=3)))
time.sleep(0.3)
while p.drain(router):
    pass
X = np.cumsum(rng.normal(scale=0.01, size=(T + 1, L)), axis=0)
msgs = [[encode_frames(f"s{k}", i, np.array([i / 120]), X[i:i + 1]) for k in range(K)] for i in range(T)]
inner = [0.0]
def drain_all():
    while True:
        try:
            while True:
                dealer.recv(zmq.NOBLOCK)
        except zmq.Again:
            pass
        try:
            while True:
                sub.recv(zmq.NOBLOCK)
        except zmq.Again:
            pass
        if not getattr(p, "backlog", False) and not zmq.zmq_poll([(router, zmq.POLLIN)], 0):
            return
        c = time.process_time()
        p.drain(router)
        inner[0] += time.process_time() - c
# warm up (compile) on first 40 ticks
for i in range(40):
    for m in msgs[i]:
        dealer.send(m)
    time.sleep(0.002); drain_all()
eng0 = p.metrics.engine_seconds.value
inner_warm = inner[0]
if hasattr(p.metrics, "stage_seconds"):
  for c in list(p.metrics.stage_seconds.children.values()) + list(p.metrics.stage_messages.children.values()): c.value = 0.0
prof = cProfile.Profile(time.process_time) if PROF else None
busy = 0.0
for i in range(40, T):
    for m in msgs[i]:
        dealer.send(m)
    time.sleep(0.003)
    t0 = time.process_time()
    if prof: prof.enable()
    drain_all()
    if prof: prof.disable()
    busy += time.process_time() - t0
n = (T - 40) * K
print(f"K={K} messages={n} drain CPU us/message={(inner[0] - inner_warm) / n * 1e6:.2f} all CPU us/message={busy / n * 1e6:.2f} engine us/msg={(p.metrics.engine_seconds.value - eng0) / n * 1e6:.2f}")
st = p.metrics.__dict__.get("stage_seconds")
if st is not None:
    for key, child in st.children.items():
        msgs_ = p.metrics.stage_messages.labels(*key).value
        print(f"  stage {key[0]:8s} {child.value / n * 1e6:8.2f} us/message  ({msgs_:.0f} messages)")
if prof:
    s = pstats.Stats(prof); s.sort_stats("tottime").print_stats(35)
