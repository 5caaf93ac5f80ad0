import numpy as np
import pytest

from drmpc.runtime import Controller
from drmpc.runtime.experience_log import ExperienceLogWriter, load_states, read_experience_log


def test_log_round_trip(tmp_path):
    ctrl = Controller("mpc", path=[[0, 0], [10, 0]])
    f = tmp_path / "run.mcap"
    sent = []
    with ExperienceLogWriter(f, metadata={"policy": "mpc"}) as log:
        pose = np.array([0.0, 0.05, 0.0])
        for k in range(5):
            t = 0.25 * (k + 1)
            people = [(3, 4.0 - 0.2 * k, 0.5)]
            cmd = ctrl.tick(t=t, pose=pose, velocity=(0.5, 0.0), people=people)
            log.log_tick(t, pose, (0.5, 0.0), people, cmd, ctrl.last_observation)
            sent.append((cmd, {k2: v.copy() for k2, v in ctrl.last_observation.items()}))
            pose = pose + [0.125, 0.0, 0.0]
    msgs = list(read_experience_log(f))
    assert [m[0] for m in msgs[:3]] == ["/drmpc/inputs", "/drmpc/decision", "/drmpc/state"]
    decisions = [m for m in msgs if m[0] == "/drmpc/decision"]
    assert [d[2]["v"] for d in decisions] == pytest.approx([c.v for c, _ in sent])
    assert decisions[2][1] == pytest.approx(0.75)
    states = load_states(f)
    assert len(states) == 5
    for got, (_, want) in zip(states, sent, strict=True):
        for key in want:
            assert np.array_equal(got[key], want[key]), key


def test_unreadable_log_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    with pytest.raises(ValueError, match="not a readable MCAP"):
        list(read_experience_log(bad))
    with pytest.raises(FileNotFoundError):
        list(read_experience_log(tmp_path / "missing.mcap"))


_KILLED_WRITER = """
import sys, time
import numpy as np
from drmpc.runtime.experience_log import ExperienceLogWriter

log = ExperienceLogWriter(sys.argv[1], metadata={"policy": "mpc"}, chunk_size=4096)
for i in range(int(sys.argv[2])):
    obs = {"x": np.full(20, i, dtype=np.float32)}
    log.log_transition(0.1 * (i + 1), obs, [0.1, 0.0], -0.5, obs, False)
print("written", flush=True)
time.sleep(120)
"""


def test_log_of_a_killed_writer_reads_up_to_its_last_complete_chunk(tmp_path):
    import signal
    import subprocess
    import sys

    from drmpc.runtime.experience_log import load_transitions, log_status, read_metadata

    f = tmp_path / "crashed.mcap"
    script = tmp_path / "writer.py"
    script.write_text(_KILLED_WRITER)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(f), "640"], stdout=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "written"
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    status = log_status(f)
    assert not status.complete
    transitions = load_transitions(f)
    # A chunk of 4 KiB holds a few transitions; only the open one may be lost.
    assert 600 <= len(transitions) < 640
    assert status.messages == len(transitions)
    assert [int(tr.obs["x"][0]) for tr in transitions] == list(range(len(transitions)))
    assert read_metadata(f) == {"policy": "mpc"}


def test_a_log_cut_anywhere_reads_a_prefix_or_fails_in_one_line(tmp_path):
    from drmpc.runtime.experience_log import LogStatus, load_transitions, log_status

    f = tmp_path / "whole.mcap"
    with ExperienceLogWriter(f, chunk_size=2048) as log:
        for i in range(60):
            obs = {"x": np.full(8, i, dtype=np.float32)}
            log.log_transition(0.1 * (i + 1), obs, [0.1, 0.0], -0.5, obs, False)
    assert log_status(f) == LogStatus(complete=True, messages=60)
    data = f.read_bytes()
    rng = np.random.default_rng(0)
    counts = []
    for cut in sorted(rng.integers(1, len(data) - 1, size=40)):
        part = tmp_path / "part.mcap"
        part.write_bytes(data[:cut])
        try:
            got = load_transitions(part)
        except ValueError as exc:
            assert "is not a readable MCAP file" in str(exc)
            assert cut < 64  # only a file cut inside its header is unreadable
            continue
        assert [int(tr.obs["x"][0]) for tr in got] == list(range(len(got)))
        counts.append(len(got))
    assert counts == sorted(counts) and counts[-1] > 50
