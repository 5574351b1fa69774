"""A wedge's arguments are judged before anything is built or run (issue 41, class 6):
variants and seeds are counted first and refused past MAX_VARIANTS with the number, a
seed beyond int64 is refused up front, and a bad --out is one line."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from takifx.runtime.wedge import MAX_VARIANTS, WedgeError, parse_seeds, wedge

BASIC = Path(__file__).resolve().parents[2] / "assets" / "pbd_basic.json"


def refused(tmp_path, **kw) -> list[str]:
    with pytest.raises(WedgeError) as e:
        wedge(BASIC, out=kw.pop("out", tmp_path / "w"), frames=1, sheet=False, **kw)
    return e.value.problems


def test_seeds_are_counted_before_they_are_listed():
    with pytest.raises(WedgeError) as e:
        parse_seeds("1-100000000000")  # was a MemoryError
    assert e.value.problems == [f"--seeds '1-100000000000': 100,000,000,000 seeds; a wedge "
                                f"runs at most {MAX_VARIANTS:,} variants (split it)"]


@pytest.mark.parametrize("kw, said", [
    ({"seeds": "18446744073709551616"}, "--seeds: the seed 18446744073709551616 is not an "
                                        "integer within int64"),
    ({"axes": ["seed=18446744073709551616"]}, "--set seed: the seed 18446744073709551616"),
    ({"axes": ["User.AttractionStrength=0:1:1000", "emitters.Spheres.capacity=1:100:1000"]},
     "1,000,000 variants (User.AttractionStrength: 1,000 × emitters.Spheres.capacity: 1,000); "
     f"a wedge runs at most {MAX_VARIANTS:,} (split it)"),
    ({"axes": ["User.AttractionStrength=0:1:1000000000000"]},
     "--set User.AttractionStrength: 0:1:1000000000000 is 1,000,000,000,000 values"),
    ({"axes": ["User.AttractionStrength=0:1:200"], "seeds": "1-100"}, "20,000 variants "
     "(User.AttractionStrength: 200 × seeds: 100)"),
])
def test_too_many_variants_and_seeds_beyond_int64_are_refused_up_front(tmp_path, kw, said):
    (p,) = refused(tmp_path, **kw)
    assert p.startswith(said), p
    assert not (tmp_path / "w").exists()  # nothing was made


def test_a_bad_out_is_one_line(tmp_path):
    (tmp_path / "file").write_text("")
    assert refused(tmp_path, out=tmp_path / "file") == [f"--out {tmp_path / 'file'}: it is not "
                                                        "a folder"]
    assert refused(tmp_path, out=tmp_path / "file" / "sub") == [
        f"--out {tmp_path / 'file' / 'sub'}: cannot write there (Not a directory)"]
    assert refused(tmp_path, out="/dev/null") == ["--out /dev/null: it is not a folder"]
    assert refused(tmp_path, out="/proc/x") == [
        "--out /proc/x: cannot write there (No such file or directory)"]


def test_the_cli_says_it_in_one_line_without_a_traceback(tmp_path):
    out = subprocess.run([sys.executable, "-m", "takifx.runtime.cli", "wedge", str(BASIC),
                          "--out", "/dev/null", "--frames", "1", "--no-sheet"],
                         capture_output=True, text=True, timeout=300,
                         env={**os.environ, "TI_SKIP_VERSION_CHECK": "ON"})
    assert out.returncode == 2, out.stderr
    assert out.stderr.splitlines() == ["--out /dev/null: it is not a folder", "nothing was run."]
