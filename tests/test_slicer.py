"""The 3D Slicer CLI modules (``fracrecon-slicer-surface``, ``fracrecon-slicer-fill``).

Their descriptions are checked against the rules of Slicer's ``ModuleDescriptionParser.cxx``
(read off its source, Slicer/SlicerExecutionModel) and, where the parser and the schema
agree, validated against a copy of ``ModuleDescription.xsd`` (tests/data). The modules are
then called as Slicer calls them: every value flag the description declares, then the
files by index, a temporary NRRD in and a ``.vtp`` (or NRRD) out, through the console
script itself; the results are those of ``fracrecon run`` and ``fracrecon fill``.
"""

from __future__ import annotations

import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from fracrecon import cli_slicer, slicer
from fracrecon.mesh import load_mesh

nrrd = pytest.importorskip("nrrd")

XSD = Path(__file__).resolve().parent / "data" / "ModuleDescription.xsd"
SCRIPTS = Path(sys.executable).parent
MODULES = [slicer.SURFACE, slicer.FILL]
COMMANDS = {
    slicer.SURFACE.executable: cli_slicer.surface_main,
    slicer.FILL.executable: cli_slicer.fill_main,
}
HEAD = ["category", "title", "description", "version", "documentation-url", "license",
        "contributor"]  # fmt: skip
VARIABLE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # the parser's validVariable


def _xml(module) -> str:
    result = CliRunner().invoke(COMMANDS[module.executable], ["--xml"])
    assert result.exit_code == 0, result.output
    return result.output


def _parameters(root: ET.Element):
    for group in root.iter("parameters"):
        for node in group:
            if node.tag not in ("label", "description"):
                yield node


def _script(name: str) -> Path:
    path = SCRIPTS / name
    if not path.exists():
        pytest.skip(f"{name} is not installed beside {sys.executable} (pip install -e .)")
    return path


def slicer_argv(xml: str, values: dict[str, str]) -> list[str]:
    """The arguments Slicer's vtkSlicerCLIModuleLogic gives the executable: each
    parameter with a long flag in document order (a boolean: the flag when true; a
    string: only when not empty; others: flag and value), then the indexed ones."""
    args, indexed = [], {}
    for node in _parameters(ET.fromstring(xml)):
        name = node.findtext("name")
        value = values.get(name, node.findtext("default") or "")
        if node.findtext("index") is not None:
            indexed[int(node.findtext("index"))] = value
        elif node.tag == "boolean":
            args += [f"--{node.findtext('longflag')}"] if value == "true" else []
        elif node.tag != "string" or value:
            args += [f"--{node.findtext('longflag')}", value]
    return args + [indexed[i] for i in sorted(indexed)]


# ---- the description -----------------------------------------------------------------


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.executable)
def test_the_description_is_well_formed_and_in_the_schema_order(module):
    xml = _xml(module)
    assert xml.startswith('<?xml version="1.0" encoding="utf-8"?>\n')  # the parser's check
    root = ET.fromstring(xml)
    assert root.tag == "executable"
    tags = [child.tag for child in root]
    assert tags[: len(HEAD)] == HEAD
    assert set(tags[len(HEAD) :]) == {"parameters"}
    assert root.findtext("title") == module.title


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.executable)
def test_every_parameter_has_a_name_and_a_flag_or_an_index(module):
    names = []
    for node in _parameters(ET.fromstring(_xml(module))):
        name, longflag, index = (node.findtext(k) for k in ("name", "longflag", "index"))
        assert name and VARIABLE.fullmatch(name), name
        assert node.findtext("label") and node.findtext("description"), name
        assert (longflag is None) != (index is None), f"{name}: a long flag or an index"
        assert node.find("flag") is None  # one character flags: none declared
        if longflag is not None:
            assert VARIABLE.fullmatch(longflag), longflag
        names.append(name)
    assert len(names) == len(set(names))


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.executable)
def test_images_and_the_model_have_a_channel_a_type_and_an_index(module):
    files = [n for n in _parameters(ET.fromstring(_xml(module))) if n.tag in ("image", "geometry")]
    assert sorted(int(n.findtext("index")) for n in files) == [0, 1]
    for node in files:
        assert node.findtext("channel") in ("input", "output")
        kinds = {"image": {"any", "scalar", "label"}, "geometry": {"model"}}[node.tag]
        assert node.get("type") in kinds
        assert node.get("fileExtensions") in (".nrrd", ".vtp")
    channels = {n.findtext("index"): n.findtext("channel") for n in files}
    assert channels == {"0": "input", "1": "output"}


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.executable)
def test_the_defaults_parse_with_the_declared_types(module):
    parse = {"integer": int, "double": float, "string": str, "string-enumeration": str}
    for node in _parameters(ET.fromstring(_xml(module))):
        if node.tag in ("image", "geometry"):
            assert node.find("default") is None
            continue
        default = node.findtext("default")
        assert default is not None, node.findtext("name")
        if node.tag == "boolean":
            assert default in ("true", "false")
            continue
        value = parse[node.tag](default)
        limits = node.find("constraints")
        if limits is not None:
            assert [c.tag for c in limits] == ["minimum", "maximum", "step"]
            low, high, step = (float(c.text) for c in limits)
            assert low <= value <= high and step > 0
        if node.tag == "string-enumeration":
            assert value in [e.text for e in node.findall("element")]


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.executable)
def test_the_description_is_valid_by_the_schema_where_it_agrees_with_the_parser(module):
    xmlschema = pytest.importorskip("xmlschema")
    # The schema is itself invalid in one place (an attribute after enumerationType's
    # complexContent); read leniently, that one error is all it reports.
    schema = xmlschema.XMLSchema(str(XSD), validation="lax")
    assert {"enumerationType" in str(e) for e in schema.all_errors} == {True}
    root = ET.fromstring(_xml(module))
    # The schema allows one <element> per enumeration; the parser, and Slicer's panel,
    # take any number: the one rule where we follow the parser.
    for node in root.iter("string-enumeration"):
        for extra in node.findall("element")[1:]:
            node.remove(extra)
    # xmlschema (4.3) refuses the fifth child of an <all> group extended by attributes
    # only (typedIndexParamType over indexedParamType), which XSD 1.0 allows (the content
    # is the base's): the images and the model are checked as the base type, <file>,
    # after their attributes are checked against the extension's.
    for group in root.iter("parameters"):
        for node in group:
            if node.tag in ("image", "geometry"):
                extension = {"reference", "type", "hidden"}
                assert set(node.attrib) <= extension | {"fileExtensions"}
                node.tag = "file"
                for name in extension & set(node.attrib):
                    del node.attrib[name]
    errors = list(schema.iter_errors(ET.tostring(root, encoding="unicode")))
    assert not errors, errors[0]


def test_the_slicer_defaults_are_the_commands_defaults():
    from fracrecon.cli import fill, run

    for module, command in ((slicer.SURFACE, run), (slicer.FILL, fill)):
        options = {p.name: p for p in command.params}
        for p in module.parameters:
            if p.tag in ("double", "integer") and p.name != "jobs":
                assert float(p.default) == float(options[p.name].default), p.name


def test_only_the_values_changed_from_their_defaults_are_passed_on():
    values = {p.name: p.default for p in slicer.SURFACE.parameters}
    values.update(inputVolume="in.nrrd", outputModel="out.vtp", preset="paper", s=1.0)
    values.update(invert=False, smooth=int(values["smooth"]), jobs=0)
    args = slicer.command_args(slicer.SURFACE, values)
    assert args == [
        "run",
        "in.nrrd",
        "-o",
        "out.vtp",
        "--s",
        "1.0",
        "--preset",
        "paper",
        "--force",
        "--quiet",
    ]  # fmt: skip  (smoothing: the preset's)


# ---- called as Slicer calls them -----------------------------------------------------


def _label_map(path: Path, labels: np.ndarray) -> Path:
    swap = np.array([[0, 1, 0], [1, 0, 0], [0, 0, 1.0]])  # voxel axes 0, 1 along P, L
    header = {
        "space": "left-posterior-superior",
        "space directions": np.diag([0.8, 0.9, 2.5]) @ swap,
        "space origin": np.array([-10.0, 5.0, 20.0]),
        "kinds": ["domain"] * 3,
    }  # fmt: skip
    nrrd.write(str(path), labels, header)
    return path


def _ellipsoid(shape=(28, 26, 10)) -> np.ndarray:
    i, j, k = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
    inside = ((i - 13.5) / 9) ** 2 + ((j - 12.5) / 7) ** 2 + ((k - 4.5) / 4.2) ** 2 < 1
    return inside.astype(np.uint8) * 3


def _call(name: str, args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run([str(_script(name)), *args], capture_output=True, text=True, timeout=300)


def test_surface_called_as_slicer_calls_it_gives_runs_model(tmp_path, cli):
    source = _label_map(tmp_path / "BCD_vtkMRMLLabelMapVolumeNodeB.nrrd", _ellipsoid())
    model = tmp_path / "BCD_vtkMRMLModelNodeB.vtp"
    xml = _call("fracrecon-slicer-surface", ["--xml"]).stdout
    argv = slicer_argv(xml, {"inputVolume": str(source), "outputModel": str(model),
                             "label": "3", "jobs": "1"})  # fmt: skip
    done = _call("fracrecon-slicer-surface", argv)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # Slicer logs all a module writes to stderr as an error
    reference = tmp_path / "run.vtp"
    result = cli("run", source, "--label", "3", "--jobs", "1", "-o", reference)
    assert result.exit_code == 0, result.output
    ours, theirs = load_mesh(model), load_mesh(reference)
    np.testing.assert_allclose(ours.bounds, theirs.bounds, rtol=0, atol=1e-6)
    assert len(ours.faces) == len(theirs.faces)


def test_fill_called_as_slicer_calls_it_keeps_the_grid_and_the_drawn_slices(tmp_path):
    drawn = np.zeros((28, 26, 10), np.uint8)
    drawn[:, :, ::3] = _ellipsoid()[:, :, ::3]
    source = _label_map(tmp_path / "BCD_in.nrrd", drawn)
    target = tmp_path / "BCD_out.nrrd"
    xml = _call("fracrecon-slicer-fill", ["--xml"]).stdout
    argv = slicer_argv(xml, {"inputVolume": str(source), "outputVolume": str(target),
                             "jobs": "1"})  # fmt: skip
    done = _call("fracrecon-slicer-fill", argv)
    assert done.returncode == 0, done.stderr
    filled, header = nrrd.read(str(target))
    _, given = nrrd.read(str(source))
    assert filled.shape == drawn.shape and filled.dtype == drawn.dtype
    np.testing.assert_array_equal(header["space directions"], given["space directions"])
    np.testing.assert_array_equal(header["space origin"], given["space origin"])
    assert header["space"] == given["space"]
    assert filled[:, :, ::3].tobytes() == drawn[:, :, ::3].tobytes()  # bit for bit
    between = filled[:, :, 1::3]
    assert np.count_nonzero(between == 3) > 0 and set(np.unique(between)) <= {0, 3}


def test_fill_with_annotated_slices_and_preset_runs_as_fill(tmp_path, cli):
    drawn = np.zeros((28, 26, 10), np.uint8)
    drawn[:, :, ::3] = _ellipsoid()[:, :, ::3]
    source = _label_map(tmp_path / "in.nrrd", drawn)
    ours, theirs = tmp_path / "ours.nrrd", tmp_path / "theirs.nrrd"
    flags = ["--annotated", "0:10:3", "--preset", "paper", "--s", "0.7", "--jobs", "1"]
    result = CliRunner().invoke(cli_slicer.fill_main, [*flags, str(source), str(ours)])
    assert result.exit_code == 0, result.output
    result = cli("fill", source, "-o", theirs, *flags)
    assert result.exit_code == 0, result.output
    assert nrrd.read(str(ours))[0].tobytes() == nrrd.read(str(theirs))[0].tobytes()


# ---- bad calls -----------------------------------------------------------------------


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.executable)
def test_a_missing_input_is_one_line_and_exit_1(tmp_path, module):
    out = tmp_path / f"out{module.files()[1].extension}"
    done = _call(module.executable, [str(tmp_path / "gone.nrrd"), str(out)])
    assert done.returncode == 1
    assert len(done.stderr.splitlines()) == 1 and "gone.nrrd" in done.stderr
    assert "Traceback" not in done.stderr and not list(tmp_path.iterdir())


def test_fill_of_a_volume_that_is_no_label_map_is_one_line_and_exit_1(tmp_path):
    source = tmp_path / "ct.nrrd"
    nrrd.write(str(source), np.linspace(-1, 1, 28 * 26 * 10).reshape(28, 26, 10))
    result = CliRunner().invoke(cli_slicer.fill_main, [str(source), str(tmp_path / "o.nrrd")])
    assert result.exit_code == 1
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert not (tmp_path / "o.nrrd").exists()


@pytest.mark.parametrize("flags", [["--preset", "fast"], ["--s", "half"], ["--jobs", "x"]])
def test_a_bad_flag_is_a_usage_error(tmp_path, flags):
    args = [*flags, str(tmp_path / "a.nrrd"), str(tmp_path / "b.vtp")]
    result = CliRunner().invoke(cli_slicer.surface_main, args)
    assert result.exit_code == 2
    assert "Traceback" not in result.output
