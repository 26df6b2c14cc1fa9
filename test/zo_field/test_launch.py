"""The launcher's choices that need no process: domain ids, run folders, arguments."""

from __future__ import annotations

from pathlib import Path

import pytest

from zo_field.launch.launcher import DOMAIN_IDS, DomainLock, run_folder
from zo_field.launch.launcher import main as launch_main


def test_domain_locks_never_share_an_id_and_free_it_on_release(tmp_path: Path) -> None:
    locks = [DomainLock(tmp_path) for _ in range(len(DOMAIN_IDS))]
    ids = [lock.acquire() for lock in locks]
    assert sorted(ids) == list(DOMAIN_IDS)  # every id once, then none is left
    with pytest.raises(RuntimeError, match=r"every ROS_DOMAIN_ID in 1\.\.101 is in use"):
        DomainLock(tmp_path).acquire()
    with pytest.raises(RuntimeError, match=f"ROS_DOMAIN_ID {ids[3]} is in use"):
        DomainLock(tmp_path).acquire(ids[3])
    locks[3].release()
    assert DomainLock(tmp_path).acquire() == ids[3]
    assert (tmp_path / f"{ids[0]}.lock").read_text().strip().isdigit()  # the holder's PID
    for lock in locks:
        lock.release()


def test_run_folders_are_created_never_reused(tmp_path: Path) -> None:
    made = [run_folder(tmp_path / "runs", "default") for _ in range(3)]
    assert [p.name for p in made] == ["default", "default-2", "default-3"]
    assert all(p.is_dir() for p in made)


@pytest.mark.parametrize(("args", "message"), [
    (["--rate", "20"], "--rate and --duration apply to --mode realtime only"),
    (["--mode", "realtime", "--iterations", "5"], "--iterations applies to lockstep"),
    (["--mode", "realtime", "--duration", "0"], "--duration must be a number of seconds > 0"),
    (["--mode", "realtime", "--duration", "5", "--rate", "5000"],
     "--rate must be in (0, 1000] Hz, got 5000.0"),
])
def test_bad_realtime_arguments_exit_2_naming_them(tmp_path: Path, capsys, args, message
                                                   ) -> None:
    assert launch_main([*args, "--check", "--runs-dir", str(tmp_path / "runs")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_a_realtime_check_derives_the_run(tmp_path: Path, capsys) -> None:
    assert launch_main(["--mode", "realtime", "--duration", "12", "--check",
                        "--runs-dir", str(tmp_path / "runs")]) == 0
    assert "240 iterations" in capsys.readouterr().out  # 12 s of 20 Hz ticks
