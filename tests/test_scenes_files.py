"""Cache files are written whole by each of several concurrent writers, with no shared temporary name."""

import os
import threading

from scenes.files import write_atomic


def test_concurrent_writers_each_land_a_whole_file_and_leave_no_temporary(tmp_path):
    path = tmp_path / "cache" / "scene.glb"
    bodies = [bytes([i]) * 200_000 for i in range(8)]
    threads = [threading.Thread(target=write_atomic, args=(path, body)) for body in bodies]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert path.read_bytes() in bodies
    assert [p.name for p in path.parent.iterdir()] == ["scene.glb"]


def test_text_is_written_as_utf8_with_the_usual_permissions(tmp_path):
    path = write_atomic(tmp_path / "run.json", '{"é": 1}')
    assert path.read_text(encoding="utf-8") == '{"é": 1}'
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask  # as open() makes files (mkstemp's are 0600)
