"""LocalStorage: atomic writes, keys that cannot escape the root, the URL factory."""

from __future__ import annotations

import os

import pytest

from worker.storage import LocalStorage, StorageError, open_storage, probe_writable


def test_put_get_round_trip_and_sizes(tmp_path):
    store = LocalStorage(tmp_path / "root")
    src = tmp_path / "src.bin"
    src.write_bytes(os.urandom(3 * 1024 * 1024 + 7))
    store.put_file("jobs/a/input.ply", src)
    store.put_bytes("jobs/a/curve.json", b"{}")
    assert store.exists("jobs/a/input.ply") and store.size("jobs/a/input.ply") == src.stat().st_size
    store.get_file("jobs/a/input.ply", tmp_path / "copy" / "in.ply")
    assert (tmp_path / "copy" / "in.ply").read_bytes() == src.read_bytes()
    with store.open_read("jobs/a/curve.json") as f:
        assert f.read() == b"{}"


def test_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    store = LocalStorage(tmp_path)
    store.put_bytes("jobs/a/result.ply", b"old")

    class Boom(Exception):
        pass

    def explode(out):
        out.write(b"half of the new")
        raise Boom

    with pytest.raises(Boom):
        store._write("jobs/a/result.ply", explode)
    assert store.path("jobs/a/result.ply").read_bytes() == b"old"
    assert os.listdir(tmp_path / "jobs" / "a") == ["result.ply"]


def test_missing_key_is_file_not_found_like_every_backend(tmp_path):
    store = LocalStorage(tmp_path)
    with pytest.raises(FileNotFoundError):
        store.open_read("jobs/x/result.ply")
    with pytest.raises(FileNotFoundError):
        store.size("jobs/x/result.ply")
    assert not store.exists("jobs/x/result.ply")


@pytest.mark.parametrize("key", ["../outside", "/etc/passwd", "jobs/../../x", "", "a\\b"])
def test_keys_cannot_escape_the_root(tmp_path, key):
    with pytest.raises(ValueError):
        LocalStorage(tmp_path).put_bytes(key, b"x")


def test_delete_prefix_removes_a_job_folder_only(tmp_path):
    store = LocalStorage(tmp_path)
    store.put_bytes("jobs/a1/x", b"1")
    store.put_bytes("jobs/a10/x", b"2")
    store.delete_prefix("jobs/a1")
    store.delete_prefix("jobs/never-existed")
    assert not store.exists("jobs/a1/x") and store.exists("jobs/a10/x")


def test_open_storage_picks_the_backend_from_the_url(tmp_path):
    assert isinstance(open_storage(str(tmp_path / "plain")), LocalStorage)
    file_store = open_storage(f"file://{tmp_path}/viaurl")
    assert isinstance(file_store, LocalStorage) and file_store.root == (tmp_path / "viaurl").resolve()
    with pytest.raises(StorageError, match="unsupported storage URL"):
        open_storage("ftp://example.org/jobs")


def test_probe_writable_fails_when_the_root_is_gone(tmp_path):
    store = LocalStorage(tmp_path / "root")
    probe_writable(store)
    os.rmdir(store.root)
    store.root.write_text("a file where the storage folder was")
    with pytest.raises(OSError):
        probe_writable(store)
