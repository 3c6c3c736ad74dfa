"""actseg.service.stream: one stream's pipeline without I/O, shared by the daemon and `actseg replay --local`.

    settings.py          what a stream runs with: its requested settings resolved (open, profile, preset, defaults)
    session.py           StreamSession: admission, block means, engine, events, sequence numbers, checkpoints
    event_policy.py      which boundary events a stream publishes (detector or threshold at lag)
    self_calibration.py  when a self-calibrating stream fits its priors, on which frames, and the fit itself
    errors.py            SessionError: a stream's refusals, each a protocol error code
"""
