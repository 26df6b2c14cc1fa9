"""The launcher's choices that need no process: domain ids and run folders."""

from __future__ import annotations

from pathlib import Path

import pytest

from zo_field.launch.launcher import DOMAIN_IDS, DomainLock, run_folder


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
