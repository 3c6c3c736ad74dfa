"""actseg.service.daemon: `actseg serve`, the ZeroMQ daemon around one StreamSession per stream.

    server.py        lifecycle: bind, restore, serve, drain, stop
    pipeline.py      ingest -> streams -> publish (the ingest ROUTER and PUB socket's task)
    control.py       status, list_streams, snapshot, close_stream (the control ROUTER's task)
    housekeeping.py  watchdog, heartbeats, timed checkpoints, idle streams
    checkpointer.py  when streams are checkpointed and restored; checkpoints.py the files
    config.py        defaults < TOML < flags; metrics.py Prometheus; logs.py JSON lines
"""
