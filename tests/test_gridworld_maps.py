"""Map and sector parsing: the original DAQN files, the project's own maps, and bad input."""
import os
from pathlib import Path

import numpy as np
import pytest

from daqn.envs.gridworld.maps import UNREACHABLE, WALL, MapFormatError, parse_map, parse_sectors
from daqn.envs.gridworld.env import default_map

ORIGINAL = Path(__file__).resolve().parents[2] / "shared" / "reference" / "original-daqn-maps"
needs_original = pytest.mark.skipif(not ORIGINAL.is_dir(), reason="original DAQN maps not available")


def write(tmp_path, text, name="m.txt"):
    path = tmp_path / name
    path.write_text(text)
    return path


GOOD = "0 0 3 3\n111\n1S0\n110\n\n1 0 3 3\n111\n0K1\n111\n\n0 1 3 3\nG\n"


@needs_original
def test_original_maps_load_unchanged():
    mr = parse_map(ORIGINAL / "full_mr_map.txt")
    assert len(mr.rooms) == 24
    assert mr.rooms[mr.start_room].xy == (5, 1) and mr.start_cell == (5, 1)
    assert mr.rooms[mr.goal_room].xy == (1, 4)
    assert sorted({mr.rooms[r].xy for r, _, _ in mr.keys}) == [(2, 3), (5, 1), (7, 2), (8, 3)]
    assert sorted(mr.rooms[r].xy for r, _, _ in mr.doors) == [(3, 4), (4, 4), (5, 1), (5, 1)]
    sectors = parse_sectors(ORIGINAL / "full_mr_map_abs.txt", mr)
    assert sum(sectors.num_sectors_per_room) == 64
    assert 1 <= min(sectors.num_sectors_per_room) and max(sectors.num_sectors_per_room) <= 5
    four = parse_map(ORIGINAL / "four_rooms.txt")
    assert four.rooms[four.start_room].xy == (1, 1) and four.start_cell == (5, 2)


@needs_original
def test_project_maps_are_not_copies_of_the_original():
    def blocks(path):
        return {b.split("\n", 1)[1] for b in Path(path).read_text().strip().split("\n\n") if "\n" in b}

    ours = blocks(default_map("toy_mr.txt")) | blocks(default_map("four_rooms.txt"))
    theirs = blocks(ORIGINAL / "full_mr_map.txt") | blocks(ORIGINAL / "four_rooms.txt")
    assert not (ours & theirs) - {"G"}


def test_project_maps_shape():
    four = parse_map(default_map("four_rooms.txt"))
    assert len(four.rooms) == 4 and four.goal_room is not None
    assert all(r.width == r.height == 10 for r in four.rooms)
    assert len(four.keys) == 1 and len(four.doors) == 1
    mr = parse_map(default_map("toy_mr.txt"))
    assert len(mr.rooms) == 24 and mr.goal_room is not None
    assert len(mr.keys) >= 4 and len(mr.doors) >= 4
    assert any((r.cells == 4).any() for r in mr.rooms), "Toy MR needs traps"
    # pyramid like Atari MR level 1: rows of 3, 5, 7 and 9 rooms
    rows = {}
    for room in mr.rooms:
        rows.setdefault(room.xy[1], []).append(room.xy[0])
    assert sorted(len(v) for v in rows.values()) == [3, 5, 7, 9]
    sectors = parse_sectors(default_map("toy_mr_abs.txt"), mr)
    counts = sectors.num_sectors_per_room
    assert min(counts) >= 1 and max(counts) <= 9


def test_keys_and_doors_are_ordered_by_room_then_y_then_x(tmp_path):
    gm = parse_map(write(tmp_path, "0 0 3 3\nK1D\nDSK\n1K1\n\n1 0 3 3\nD0K\n000\n000\n"))
    assert gm.keys == [(0, 0, 0), (0, 2, 1), (0, 1, 2), (1, 2, 0)]
    assert gm.doors == [(0, 2, 0), (0, 0, 1), (1, 0, 0)]


def test_missing_rows_are_unreachable(tmp_path):
    gm = parse_map(write(tmp_path, "0 0 3 4\n111\n1S1\n"))
    cells = gm.rooms[0].cells
    assert cells.shape == (4, 3)
    assert (cells[2:] == UNREACHABLE).all() and cells[0, 0] == WALL


@pytest.mark.parametrize(
    "text, line, fragment",
    [
        ("0 0 3 3\n111\n1S1\n1X1\n", 4, "unknown character 'X' at column 2"),
        ("0 0 3 3\n111\n1S11\n111\n", 3, "row has 4 cells, header says W=3"),
        ("0 0 3\n111\n1S1\n111\n", 1, "block header must be 'X Y W H'"),
        ("a b 3 3\n111\n1S1\n111\n", 1, "block header must be 'X Y W H'"),
        ("0 --1 3 3\n111\n1S1\n111\n", 1, "block header must be 'X Y W H'"),
        ("0 0 0 3\n\n", 1, "room size W H must be positive"),
        ("0 0 3 2\n111\n1S1\n111\n", 4, "more than H=2 rows"),
        ("0 0 3 3\n111\n1S1\n111\n\n0 0 3 3\n111\n101\n111\n", 6, "defined twice"),
        ("0 0 3 3\n111\n1S1\n1S1\n", 4, "second start cell"),
    ],
)
def test_map_errors_name_file_line_and_problem(tmp_path, text, line, fragment):
    path = write(tmp_path, text)
    with pytest.raises(MapFormatError) as err:
        parse_map(path)
    assert str(path) in str(err.value) and f"line {line}" in str(err.value)
    assert fragment in str(err.value)
    assert isinstance(err.value, ValueError) and err.value.line == line


def test_map_without_start_is_an_error(tmp_path):
    with pytest.raises(MapFormatError, match="no start cell"):
        parse_map(write(tmp_path, "0 0 3 3\n111\n101\n111\n"))


def test_sector_labels_follow_first_appearance(tmp_path):
    gm = parse_map(write(tmp_path, GOOD))
    sectors = parse_sectors(write(tmp_path, "1 0 3 3\n|||\nxy|\n|||\n\n0 0 3 3\n|||\n|ba\n||a\n\n0 1 3 3\nG\n", "s.txt"), gm)
    assert sectors.names[0] == ["b", "a"] and sectors.names[1] == ["x", "y"]
    assert sectors.labels[0][1, 1] == 0 and sectors.labels[0][2, 2] == 1 and sectors.labels[0][0, 0] == -1
    assert sectors.num_sectors_per_room == [2, 2, 0]


@pytest.mark.parametrize(
    "sector_text, line, fragment",
    [
        ("0 0 3 3\n|||\n|aa\n||b\n\n1 0 3 3\n|||\naa|\n|||\n\n0 1 3 3\nG\n", None, None),
        ("0 0 3 3\na||\n|aa\n||a\n\n1 0 3 3\n|||\naa|\n|||\n\n0 1 3 3\nG\n", 2, "lies on a wall"),
        ("0 0 3 3\n|||\n|a|\n||a\n", 3, "not one 4-connected region"),
        ("0 0 3 3\n|||\n|aa\n||a\n\n5 5 3 3\n|||\n|a|\n|||\n", 6, "room (5,5) is not a room"),
        ("0 0 4 3\n||||\n|aa|\n||a|\n", 1, "is 4x3 here but 3x3 in the map"),
        ("0 0 3 3\n|||\n|aa\n||a\n", None, "no sector block for map rooms [(1, 0), (0, 1)]"),
    ],
)
def test_sector_errors(tmp_path, sector_text, line, fragment):
    gm = parse_map(write(tmp_path, GOOD))
    path = write(tmp_path, sector_text, "s.txt")
    if fragment is None:
        assert parse_sectors(path, gm).num_sectors_per_room == [2, 1, 0]
        return
    with pytest.raises(MapFormatError) as err:
        parse_sectors(path, gm)
    assert str(path) in str(err.value) and fragment in str(err.value)
    assert err.value.line == line


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="map file not found: .*nope.txt"):
        parse_map(tmp_path / "nope.txt")
    with pytest.raises(FileNotFoundError, match="sector file not found: .*nope_abs.txt"):
        parse_sectors(tmp_path / "nope_abs.txt", parse_map(write(tmp_path, GOOD)))


def test_directory_is_not_a_map_file(tmp_path):
    (tmp_path / "maps").mkdir()
    with pytest.raises(MapFormatError, match="is a directory, not a map file") as err:
        parse_map(tmp_path / "maps")
    assert err.value.path == str(tmp_path / "maps")
    with pytest.raises(MapFormatError, match="is a directory, not a sector file"):
        parse_sectors(tmp_path / "maps", parse_map(write(tmp_path, GOOD)))


@pytest.mark.parametrize(
    "data, line, fragment",
    [
        (b"0 0 3 3\n111\n1S1\n1\xe91\n", 4, "is not UTF-8 text (byte 0xe9 at offset 17)"),  # Latin-1
        (b"\x89PNG\r\n\x1a\n\x00\x00", 3, "looks binary, not a map file (NUL byte at offset 8)"),
        (b"\xff\xfe0\x00 \x000\x00", 1, "looks binary"),  # UTF-16
    ],
)
def test_binary_or_non_utf8_file_names_file_and_byte(tmp_path, data, line, fragment):
    path = tmp_path / "m.txt"
    path.write_bytes(data)
    with pytest.raises(MapFormatError) as err:
        parse_map(path)
    assert str(err.value).startswith(f"{path}, line {line}: ") and fragment in str(err.value)


def test_utf8_bom_is_not_a_cell(tmp_path):
    path = tmp_path / "m.txt"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD.encode())
    assert parse_map(path).start_cell == (1, 1)


@pytest.mark.skipif(not Path("/proc/self/mem").is_file(), reason="needs Linux /proc")
def test_file_whose_read_fails_is_a_map_format_error():
    # /proc/self/mem is a regular file whose read at offset 0 fails with EIO, even for root
    with pytest.raises(MapFormatError, match="/proc/self/mem: cannot be read: Input/output error"):
        parse_map("/proc/self/mem")


def test_unreadable_file_names_file_and_reason(tmp_path):
    path = write(tmp_path, GOOD)
    path.chmod(0)
    try:
        if os.access(path, os.R_OK):  # root (tests run as root in CI) reads it anyway
            pytest.skip("running with permission to read a mode-000 file")
        with pytest.raises(MapFormatError, match=f"{path}: cannot be read: Permission denied"):
            parse_map(path)
    finally:
        path.chmod(0o644)


@pytest.mark.parametrize(
    "room0, line, fragment",
    [
        # the floor cell right of the start cell (x=2, y=1) marked as a wall
        ("|||\n|a|\n||b\n", 3, "room (0,0): no sector label at column 3 (cell x=2, y=1), which is floor"),
        # the start cell itself
        ("|||\n||a\n||a\n", 3, "room (0,0): no sector label at column 2 (cell x=1, y=1), which is floor"),
        # the block stops before the last floor row
        ("|||\n|aa\n", 3, "room (0,0): block ends before row 3, but cell x=2, y=2 is floor"),
    ],
)
def test_unlabelled_floor_cell_is_an_error_naming_room_and_cell(tmp_path, room0, line, fragment):
    gm = parse_map(write(tmp_path, GOOD))
    path = write(tmp_path, f"0 0 3 3\n{room0}\n1 0 3 3\n|||\naa|\n|||\n\n0 1 3 3\nG\n", "s.txt")
    with pytest.raises(MapFormatError) as err:
        parse_sectors(path, gm)
    assert str(err.value).startswith(f"{path}, line {line}: ") and fragment in str(err.value)


def test_keys_and_doors_need_a_sector_but_traps_do_not(tmp_path):
    gm = parse_map(write(tmp_path, "0 0 4 3\n1111\nSKDT\n1111\n"))
    assert parse_sectors(write(tmp_path, "0 0 4 3\n||||\naaa|\n||||\n", "ok.txt"), gm).names == [["a"]]
    with pytest.raises(MapFormatError, match="column 2 \\(cell x=1, y=1\\), which is a key in the map"):
        parse_sectors(write(tmp_path, "0 0 4 3\n||||\na|||\n||||\n", "key.txt"), gm)
    with pytest.raises(MapFormatError, match="column 3 \\(cell x=2, y=1\\), which is a door in the map"):
        parse_sectors(write(tmp_path, "0 0 4 3\n||||\naa||\n||||\n", "door.txt"), gm)


def test_draw_map_writes_a_png_per_room_grid(tmp_path):
    import matplotlib.image

    from daqn.envs.gridworld.render import draw_map

    plain = draw_map(tmp_path / "mr.png", default_map("toy_mr.txt"), cell_px=4)
    coloured = draw_map(tmp_path / "mr_sectors.png", default_map("toy_mr.txt"), default_map("toy_mr_abs.txt"), cell_px=4)
    a, b = matplotlib.image.imread(plain), matplotlib.image.imread(coloured)
    assert a.shape == b.shape and a.shape[1] > a.shape[0]  # 9 rooms wide, 4 high
    assert not np.array_equal(a, b)  # the sectors tint the floor
