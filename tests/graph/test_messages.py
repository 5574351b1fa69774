"""Small ones of issue 41 (class 9): one problem is one line whatever a name holds, a
did-you-mean never suggests the name itself, a path may not end in a dot, and a wedge's
unbalanced brackets say so."""

import pytest

from takifx.graph import GraphError, compile_data
from takifx.graph.errors import Problem, did_you_mean
from takifx.graph.paths import PathError, parse_path
from takifx.runtime.wedge import WedgeError, parse_values


def test_a_name_holding_a_line_separator_stays_on_one_line():
    g = {"name": "g", "fixed_dt": 1 / 60, "emitters": [{
        "name": "E", "capacity": 4, "particle_spawn": [{"module": "sphere_\u2028location"}]}]}
    with pytest.raises(GraphError) as e:
        compile_data(g)
    for p in e.value.problems:
        assert len(str(p).splitlines()) == 1, str(p)
    assert "sphere_\\u2028location" in str(e.value.problems[0])
    assert str(Problem("x", "a\u2029b\x85c")) == "<graph>: x: a\\u2029b\\u0085c"


def test_did_you_mean_is_never_the_name_itself():
    assert did_you_mean("fifo.json", ["fifo.json"]) == ""
    assert did_you_mean("fifo.json", ["fifo.json", "fifa.json"]) == "; did you mean 'fifa.json'?"


@pytest.mark.parametrize("text, said", [
    ("particle_update.drag.", "the path ends in a dot (column 21)"),
    ("particle_update..drag", "a dot at column 17 follows no name"),
    (".capacity", "a dot at column 1 follows no name"),
])
def test_a_path_with_a_stray_dot_is_refused(text, said):
    with pytest.raises(PathError) as e:
        parse_path(text)
    assert str(e.value) == said


def test_unbalanced_brackets_in_a_wedge_value_say_so():
    with pytest.raises(WedgeError) as e:
        parse_values("[1,2", "--set X")
    assert e.value.problems == ["--set X: the brackets in '[1,2' do not match (a [ or { is not "
                                "closed)"]
