"""``kneepipe export --format anybody``: the AnyScript text of the TF and PF joints.

AnyBody is not available here, so the file is not run: these tests check its syntax structure
(against the AMMR conventions of the research note ``joint-models.md`` section 2.1: segment-fixed
frames, kinematic measures, drivers, interpolated functions of one knee angle), that its numbers
are the export tables', and the command's file handling.
"""

from __future__ import annotations

import errno
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from export_helpers import copy_study, shared_predicted_study

from kneepipe.cli import main as cli
from kneepipe.config import load_config
from kneepipe.export.anybody import CLASSES, DATA_ROWS, FRAMES, anyscript_text, joint_data
from kneepipe.export.study import plan_subject
from kneepipe.export.tables import knee_tables
from kneepipe.models import build_models
from kneepipe.models.synthetic import synthetic_subject
from kneepipe.paths import StudyPaths

GRID = np.arange(-10.0, 121.0, 1.0)
IDS = ("hinge-hinge", "ma-ma", "int-ma", "fha-ma", "fourbar-ma")
#: AnyScript classes the research note's section 2.1 names (AMMR's LegTLEM/Jnt.any, AnyPyTools'
#: Knee.any) and the interpolation function class the issue names.
NOTE_CLASSES = {"AnyRevoluteJoint", "AnyKinPLine", "AnyKinEqSimpleDriver", "AnyKinLinear"}
INTERPOLATION_CLASS = "AnyFunInterpol"
#: Standard AnyScript classes the note does not name (folder, variable, reference, the
#: rotational measure and the interpolation driver), documented as such in the module.
OTHER_CLASSES = {"AnyFolder", "AnyVar", "AnyRefFrame", "AnyKinRotational",
                 "AnyKinEqInterPolDriver"}


# --- a small AnyScript parser (the subset the file uses) -------------------------------------

_TOKEN = re.compile(r"\s*(?:(//[^\n]*)|([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)"
                    r"|([A-Za-z_][A-Za-z0-9_]*)|(\.+)|([{}=;,&]))")


@dataclass
class Obj:
    """A declared object: its class, members (name -> value) and child objects."""

    cls: str
    name: str
    members: dict[str, object] = field(default_factory=dict)
    children: dict[str, Obj] = field(default_factory=dict)
    reference: str | None = None


def tokens(text: str) -> list[tuple[str, str]]:
    out, pos = [], 0
    text = text.rstrip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        assert m and m.end() > pos, f"unexpected text at {pos}: {text[pos:pos + 30]!r}"
        pos = m.end()
        kind = ("comment", "number", "name", "dots", "punct")[m.lastindex - 1]
        if kind != "comment":
            out.append((kind, m.group(m.lastindex)))
    return out


class Parser:
    def __init__(self, text: str) -> None:
        self.toks = tokens(text)
        self.i = 0

    def peek(self, k: int = 0) -> tuple[str, str]:
        return self.toks[self.i + k] if self.i + k < len(self.toks) else ("eof", "")

    def take(self, value: str | None = None, kind: str | None = None) -> str:
        k, v = self.peek()
        assert (value is None or v == value) and (kind is None or k == kind), \
            f"expected {value or kind}, got {v!r} (token {self.i})"
        self.i += 1
        return v

    def program(self) -> list[Obj]:
        objs = []
        while self.peek()[0] != "eof":
            item = self.statement()
            assert isinstance(item, Obj), "only declarations at the top level"
            objs.append(item)
        return objs

    def statement(self) -> Obj | tuple[str, object]:
        """``Class [&]Name = {body} | value ;`` or ``member.path = value ;``."""
        first = self.take(kind="name")
        if first.startswith("Any") and self.peek()[1] != "=" and self.peek()[0] != "dots":
            ref = self.peek()[1] == "&"
            if ref:
                self.take("&")
            name = self.take(kind="name")
            self.take("=")
            if ref:
                obj = Obj(first, name, reference=self.path())
            elif self.peek()[1] == "{" and first != "AnyVar":
                self.take("{")
                obj = Obj(first, name)
                while self.peek()[1] != "}":
                    item = self.statement()
                    if isinstance(item, Obj):
                        assert item.name not in obj.children, f"{item.name} declared twice"
                        obj.children[item.name] = item
                    else:
                        obj.members[item[0]] = item[1]
                self.take("}")
            else:
                obj = Obj(first, name, members={"value": self.value()})
            self.take(";")
            return obj
        name = first
        while self.peek()[0] == "dots":
            self.take(".")
            name += "." + self.take(kind="name")
        self.take("=")
        value = self.value()
        self.take(";")
        return name, value

    def path(self) -> str:
        out = ""
        if self.peek()[0] == "dots":
            out = self.take(kind="dots")
        out += self.take(kind="name")
        while self.peek()[0] == "dots":
            assert self.take(kind="dots") == "."
            out += "." + self.take(kind="name")
        return out

    def value(self) -> object:
        k, v = self.peek()
        if v == "{":
            self.take("{")
            items = [self.value()]
            while self.peek()[1] == ",":
                self.take(",")
                items.append(self.value())
            self.take("}")
            return items
        if k == "number":
            self.take()
            return float(v)
        return self.path()


def parse(text: str) -> list[Obj]:
    return Parser(text).program()


def walk(obj: Obj):
    yield obj
    for child in obj.children.values():
        yield from walk(child)


# --- fixtures ----------------------------------------------------------------------------------

@pytest.fixture(scope="module", params=[0, 5])
def subject_tables(request):
    data, _ = synthetic_subject(request.param, subject=f"SYN{request.param}")
    models = build_models(IDS, data)
    return {m: knee_tables(km, data.T_femur_acs, data.T_tibia_acs, data.T_patella_acs, GRID)
            for m, km in models.items()}


def _numbers_of(folder: Obj, joint: str) -> tuple[np.ndarray, np.ndarray]:
    fun = folder.children[joint].children["Functions"]
    return np.asarray(fun.members["T"], dtype=float), np.asarray(fun.members["Data"], dtype=float)


# --- (1) structure ------------------------------------------------------------------------------

def test_the_text_is_well_formed_anyscript(subject_tables):
    for m, tables in subject_tables.items():
        text = anyscript_text(tables, "SYN", m, source="kneepipe test")
        code = "\n".join(line.split("//")[0] for line in text.splitlines())
        assert code.count("{") == code.count("}"), m
        depth = 0
        for ch in code:
            depth += {"{": 1, "}": -1}.get(ch, 0)
            assert depth >= 0, m
        # every statement ends with ';': each closing brace of an object is followed by ';',
        # and every line that is not an opening, a continuation or a comment ends with ';'
        for line in (ln.strip() for ln in code.splitlines()):
            assert not line or line.endswith(("{", ",", ";")), (m, line)
        top = parse(text)  # raises on a statement without ';' or an unbalanced array
        assert [o.cls for o in top] == ["AnyFolder"], m


def test_declared_classes_are_the_notes_and_the_declared_standard_ones(subject_tables):
    assert set(CLASSES) <= NOTE_CLASSES | {INTERPOLATION_CLASS} | OTHER_CLASSES
    (folder,) = parse(anyscript_text(subject_tables["ma-ma"], "S01", "ma-ma"))
    used = {o.cls for o in walk(folder)}
    assert used <= set(CLASSES)
    assert {"AnyKinLinear", INTERPOLATION_CLASS} <= used  # AMMR's measure, the class
    refs = {o.name: o.reference for o in walk(folder) if o.reference and o.cls == "AnyRefFrame"}
    assert {n for n in FRAMES} <= set(refs)
    assert all(refs[n] == FRAMES[n][1] for n in FRAMES)
    for joint, child in (("TF", "TibiaACS"), ("PF", "PatellaACS")):
        j = folder.children[joint]
        for measure in ("Lin", "Rot"):
            ch = j.children[measure].children
            assert ch["ref0"].reference == "..FemurACS"
            assert ch["ref1"].reference == f"..{child}"
        rot = j.children["Rot"].members
        assert (rot["Type"], rot["Axis1"], rot["Axis2"], rot["Axis3"]) == (
            "RotAxesAngles", "z", "x", "y")
        assert j.children["Lin"].members["Ref"] == 0.0
        drv = j.children["Driver"]
        assert drv.cls == "AnyKinEqInterPolDriver"
        assert {c.reference for c in drv.children.values()} == {".Lin", ".Rot"}
        assert drv.members["T"] == ".Functions.T" and drv.members["Data"] == ".Functions.Data"
        assert drv.members["Reaction.Type"] == ["On"] * 6


def test_arrays_have_consistent_lengths_and_the_numbers_parse(subject_tables):
    for m, tables in subject_tables.items():
        text = anyscript_text(tables, "SYN", m)
        (folder,) = parse(text)
        for joint in ("TF", "PF"):
            T, data = _numbers_of(folder, joint)
            assert T.ndim == 1 and data.shape == (len(DATA_ROWS), len(T)), (m, joint)
            assert np.all(np.isfinite(data)) and np.all(np.diff(T) > 0), (m, joint)
        np.testing.assert_array_equal(_numbers_of(folder, "TF")[0], _numbers_of(folder, "PF")[0])
        lo = folder.children["FlexionMin_rad"].members["value"]
        hi = folder.children["FlexionMax_rad"].members["value"]
        assert (lo, hi) == (np.radians(tables.range_deg[0]), np.radians(tables.range_deg[1]))
        assert "-0.0," not in text and "nan" not in text.lower()


# --- (2) numbers ------------------------------------------------------------------------------

def test_the_numbers_are_the_export_tables(subject_tables):
    for m, tables in subject_tables.items():
        (folder,) = parse(anyscript_text(tables, "SYN", m))
        for joint, table in (("TF", tables.tf), ("PF", tables.pf)):
            T, data = _numbers_of(folder, joint)
            np.testing.assert_allclose(np.degrees(T), table.knots_deg, rtol=0, atol=1e-9)
            np.testing.assert_allclose(data[:3].T, table.translations_m, rtol=0, atol=1e-9)
            # the z angle turns about +z (AnyBody), the table's first angle about -z
            np.testing.assert_allclose(data[3], -table.rotations_rad[:, 0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(data[4:].T, table.rotations_rad[:, 1:], rtol=0,
                                       atol=1e-9)
            _, want = joint_data(table)
            np.testing.assert_array_equal(data, want)  # every digit: repr round-trips


def test_a_hinge_tf_flexion_row_is_minus_the_knee_angle(subject_tables):
    (folder,) = parse(anyscript_text(subject_tables["hinge-hinge"], "SYN", "hinge-hinge"))
    T, data = _numbers_of(folder, "TF")
    np.testing.assert_allclose(data[3], -T, atol=1e-9)  # JCS flexion = the knee angle


def test_a_left_knee_says_it_is_mirrored(subject_tables):
    text = anyscript_text(subject_tables["ma-ma"], "S01", "ma-ma", side="left")
    assert "LEFT knee, exported mirrored" in text
    assert "LEFT" not in anyscript_text(subject_tables["ma-ma"], "S01", "ma-ma")


# --- (3) the command -----------------------------------------------------------------------------

@pytest.fixture
def study(tmp_path_factory, tmp_path):
    return copy_study(shared_predicted_study(tmp_path_factory), tmp_path)


def _paths(study: Path) -> StudyPaths:
    return StudyPaths.from_config(load_config(study))


def test_cli_writes_one_file_per_model_with_the_plans_numbers(study):
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "anybody", "--model",
                                   "ma-ma", "--model", "int-ma"])
    assert res.exit_code == 0, res.output
    paths = _paths(study)
    folder = paths.export_dir("anybody", "S01")
    assert sorted(p.name for p in folder.iterdir()) == ["S01_int-ma.any", "S01_ma-ma.any"]
    assert "S01_ma-ma.any" in res.output
    plan = plan_subject(load_config(study), paths, "S01", ["ma-ma"], "anybody")
    (top,) = parse((folder / "S01_ma-ma.any").read_text())
    _, data = _numbers_of(top, "PF")
    np.testing.assert_array_equal(data, joint_data(plan.models[0].tables.pf)[1])


def test_cli_writes_atomically(study, monkeypatch):
    paths = _paths(study)
    dest = paths.export_model("anybody", "S01", "ma-ma", "any")
    dest.parent.mkdir(parents=True)
    dest.write_text("old\n")

    def fail(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("kneepipe.io.atomic.os.replace", fail)
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "anybody", "--model",
                                   "ma-ma"])
    assert res.exit_code == 1 and "cannot write" in res.output
    assert dest.read_text() == "old\n"  # the old file is whole, no temporary file is left
    assert [p.name for p in dest.parent.iterdir()] == [dest.name]


def test_cli_refuses_a_bad_model_and_writes_nothing(study):
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "anybody",
                                   "--model", "ma-ma", "--model", "nope-ma"])
    assert res.exit_code == 1
    assert "models.json [model_ids]: model 'nope-ma' was not calibrated" in res.output
    assert not (_paths(study).output / "export").exists()


def test_cli_refuses_into_for_anybody(study, tmp_path):
    res = CliRunner().invoke(cli, ["export", str(study), "--format", "anybody", "--into",
                                   str(tmp_path / "gait2392.osim")])
    assert res.exit_code == 1 and "--into is for --format opensim only" in res.output
    assert not (_paths(study).output / "export").exists()
