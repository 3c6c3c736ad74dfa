"""actseg.service.daemon: `actseg serve`, the ZeroMQ daemon around one OnlineSegmenter per stream.

    config.py    defaults < TOML < flags          session.py  one stream (engine, counters, seq, events)
    server.py    sockets and asyncio tasks         events.py   boundary-event policy (replaceable)
    metrics.py   Prometheus                        recorder.py --record-dir session archives
    logs.py      JSON lines on stderr              sdnotify.py systemd READY/WATCHDOG/STOPPING
"""
