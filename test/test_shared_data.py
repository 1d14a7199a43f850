"""The shared-data lookup used by the tests and tcsfm bench."""

from tcsfm_ros.shared_data import find_shared_dir, shared_dir_candidates


def test_environment_variable_comes_first(tmp_path, monkeypatch):
    (tmp_path / 'reference').mkdir()
    (tmp_path / 'reference' / 'README.md').write_text('x')
    monkeypatch.setenv('TCSFM_SHARED_DIR', str(tmp_path))
    assert shared_dir_candidates()[0] == tmp_path
    assert find_shared_dir() == tmp_path


def test_missing_marker_gives_none(tmp_path, monkeypatch):
    monkeypatch.setenv('TCSFM_SHARED_DIR', str(tmp_path))
    assert find_shared_dir('no/such/marker-file') is None


def test_unset_variable_is_skipped(monkeypatch):
    monkeypatch.delenv('TCSFM_SHARED_DIR', raising=False)
    names = [str(candidate) for candidate in shared_dir_candidates()]
    assert names[-1] == '/work/shared' and all(names)
