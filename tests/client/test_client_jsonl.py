"""JSON lines carry every field of every published message, so the lines alone tell a provisional event from a
final one and show retractions: `boundary_events.standing` on lines read back equals it on the messages."""
import json

from actseg.client.boundary_events import standing
from actseg.client.cli.main import main
from actseg.client.jsonl import lines
from actseg.client.local_replay import replay_local
from actseg.client.replay_input import load_replay_input
from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update
from tests.helpers import DATA, without_incarnation

AMC = DATA / "cmu" / "86_01_excerpt.amc"


def field_names(cls) -> set:
    return {f.name for f in cls.FIELDS} | {"type"}


def test_jsonl_lines_carry_every_field_and_standing_works_on_them(tmp_path):
    out = tmp_path / "local.jsonl"
    assert main(["replay", str(AMC), "--channels", "arms", "--local", "--jsonl", str(out), "--stream", "amc",
                 "--lag", "120", "--order", "3", "--decimation", "1", "--quiet"]) == 0   # the paper's priors, 120 Hz
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["type"] for r in (rows[0], rows[-1])] == ["stream_opened", "stream_closed"]
    assert set(rows[0]) == field_names(StreamOpened) and rows[0]["dt"] == 1 / 120 and rows[0]["lag"] == 120
    assert rows[1]["type"] == "stream_profile" and rows[1]["status"] == "fixed" and rows[1]["order"] == 3
    assert rows[-1] == {"type": "stream_closed", "stream": "amc", "incarnation": rows[0]["incarnation"], "seq": 382,
                        "frames": 360, "reason": "close"}
    updates = [r for r in rows if r["type"] == "update"]
    # one line per analysis frame, at its input frame: the message's step is spelled out in the frames
    assert len(updates) == 360 and all(set(r) == field_names(Update) - {"step"} for r in updates)
    assert [r["ts"] for r in updates[:3]] == [0.0, 1 / 120, 2 / 120]

    events = [r for r in rows if r["type"] == "boundary"]
    assert len(events) == 20 and all(set(r) == field_names(Boundary) for r in events)
    # event e1 is revised 11 times, moves from frame 164 to 190 and is finally retracted
    e1 = [r for r in events if r["id"] == "amc:e1"]
    assert [r["revision"] for r in e1] == list(range(12))
    assert (e1[0]["frame"], e1[-1]["frame"]) == (164, 190)
    assert [r["final"] for r in e1] == [False] * 11 + [True]
    assert [r["confirmed"] for r in e1] == [True] * 8 + [False] * 4
    kept = standing(events)
    assert [(r["id"], r["frame"], r["p"], r["revision"]) for r in kept] == [("amc:e0", 42, 1.0, 2),
                                                                             ("amc:e2", 281, 1.0, 4)]

    # the same events from the messages themselves
    inp = load_replay_input(AMC, channels="arms")
    messages = list(replay_local(inp, "amc", {"lag": 120, "order": 3, "decimation": 1}))
    assert without_incarnation([r for m in messages for r in lines(m)]) == without_incarnation(rows)
    assert [(m.id, m.frame, m.revision) for m in standing(m for m in messages if isinstance(m, Boundary))] == \
        [(r["id"], r["frame"], r["revision"]) for r in kept]
    assert isinstance(messages[-1], StreamClosed)
