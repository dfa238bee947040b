"""No student file a user receives can run code ("No file a user receives can run code").

``student.pt2``: ``torch.export.load`` hands every symbolic shape's text to ``sympy.sympify``,
i.e. to ``eval``; the archive must be refused before torch sees it (the payloads below touch a
marker file in the test's folder, and a control shows that plain torch runs them).
``student.safetensors``: weights plus architecture metadata, rebuilt with neither torch.export
nor pickle; bad metadata is refused naming the field.
"""
import json
import pickle
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch
from torch import nn

from torchrl_fmirl.training import DeployedPolicy, UnsafeStudentError, check_student_file, export_student, load_student

ROOT = Path(__file__).resolve().parents[2]
DS, DA = 3, 2


def ppo_student() -> DeployedPolicy:
    """The PPO recipe's student: the mean MLP of ``make_student`` behind the training statistics."""
    from torchrl_fmirl.modules.student import make_student, student_mean_network

    actor, _ = make_student(DS, DA, hidden_sizes=(8, 8))
    return DeployedPolicy(student_mean_network(actor), torch.randn(DS), torch.rand(DS) + 0.5,
                          -0.5 * torch.ones(DA), 0.5 * torch.ones(DA))


def sac_student() -> DeployedPolicy:
    """The SAC recipe's student: ``TanhMeanNetwork`` (tanh-squashed first half of a ReLU MLP)."""
    from torchrl_fmirl.experts.rl import TanhMeanNetwork, make_sac_actor

    actor = make_sac_actor(DS, DA, hidden=(8,), action_low=-2.0, action_high=1.0)
    return DeployedPolicy(TanhMeanNetwork(actor), torch.randn(DS), torch.rand(DS) + 0.5,
                          -torch.ones(DA), torch.ones(DA))


def linear_student() -> DeployedPolicy:
    return DeployedPolicy(nn.Linear(DS, DA), torch.zeros(DS), torch.ones(DS), -torch.ones(DA), torch.ones(DA))


def unbounded_student() -> DeployedPolicy:
    """An action space without bounds (gymnasium's ±inf): clipping is a no-op, and the file is valid."""
    inf = float("inf")
    return DeployedPolicy(nn.Linear(DS, DA), torch.zeros(DS), torch.ones(DS), torch.full((DA,), -inf),
                          torch.full((DA,), inf))


STUDENTS = {"ppo": ppo_student, "sac": sac_student, "linear": linear_student, "unbounded": unbounded_student}
OBSERVATIONS = [torch.randn(DS) * 3, torch.randn(5, DS) * 3, torch.randn(2, 4, DS) * 3]


def _tamper_pt2(src: Path, dst: Path, edit) -> Path:
    """Copy the archive ``src`` to ``dst``; ``edit(name, bytes) -> [(name, bytes), ...]``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            for name, data in edit(item.filename, zin.read(item.filename)):
                zout.writestr(name, data)
    return dst


PAYLOAD_PLACES = ["input_size", "output_size", "program_entry_the_old_check_skipped"]


@pytest.mark.parametrize("place", PAYLOAD_PLACES)
def test_pt2_whose_symbolic_shape_is_code_is_refused_and_the_payload_does_not_run(tmp_path, place):
    """Bug: check_student_file never read the symbolic shapes, and checked only ``models/*.json``
    while torch.export.load reads every ``models/`` entry; a shape whose text is Python ran."""
    policy = linear_student().eval()
    good = export_student(policy, tmp_path / "student.pt2")
    marker = tmp_path / "pwned"
    payload = f"__import__('pathlib').Path({str(marker)!r}).touch()"

    def evil(program: bytes) -> bytes:
        program = json.loads(program)
        values = program["graph_module"]["graph"]["tensor_values"]
        name = "maximum" if place == "output_size" else "observation"
        assert "as_expr" in values[name]["sizes"][0]  # the dynamic batch size is symbolic text
        values[name]["sizes"][0]["as_expr"]["expr_str"] = payload
        return json.dumps(program).encode()

    def edit(name, data):
        if place != "program_entry_the_old_check_skipped":
            return [(name, evil(data) if name.endswith("models/model.json") else data)]
        # a second program "xyz", stored as models/xyz_json (torch strips 5 characters, not ".json")
        copies = {"models/model.json": "models/xyz_json", "sample_inputs/model.pt": "sample_inputs/xyz.pt",
                  "model_weights_config.json": "xyz_weights_config.json",
                  "model_constants_config.json": "xyz_constants_config.json"}
        return [(name, data)] + [(name.replace(old, new), evil(data) if new.startswith("models/") else data)
                                 for old, new in copies.items() if name.endswith(old)]

    bad = _tamper_pt2(good, tmp_path / "bad.pt2", edit)
    try:  # control: plain torch.export.load evaluates the text (sympy.sympify) and runs the payload
        torch.export.load(str(bad))
    except Exception:
        pass
    assert marker.exists()
    marker.unlink()

    expected = re.escape(f"{bad}: refused, ") + (
        r"unexpected entry models/xyz_json" if place == "program_entry_the_old_check_skipped"
        else r"models/model\.json has a symbolic shape that is not a size formula .*__import__")
    with pytest.raises(UnsafeStudentError, match=expected):
        check_student_file(bad)
    with pytest.raises(UnsafeStudentError, match=expected):
        load_student(bad)
    assert not marker.exists()
    with torch.no_grad():  # the genuine one still loads
        torch.testing.assert_close(load_student(good)(OBSERVATIONS[1]), policy(OBSERVATIONS[1]))


@pytest.mark.slow  # subprocess smoke of the CLI; the loader itself is checked above
def test_evaluate_cli_refuses_a_pt2_whose_symbolic_shape_is_code(tmp_path):
    """Bug: ``fmirl-evaluate --policy`` (recipes/tools/evaluate.py) ran the payload of a crafted
    symbolic shape; it must stop with the refusal, before any env is built."""
    good = export_student(linear_student(), tmp_path / "student.pt2")
    marker = tmp_path / "pwned"

    def edit(name, data):
        if name.endswith("models/model.json"):
            program = json.loads(data)
            size = program["graph_module"]["graph"]["tensor_values"]["observation"]["sizes"][0]
            size["as_expr"]["expr_str"] = f"__import__('pathlib').Path({str(marker)!r}).touch()"
            data = json.dumps(program).encode()
        return [(name, data)]

    bad = _tamper_pt2(good, tmp_path / "bad.pt2", edit)
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "tools" / "evaluate.py"), "--policy", str(bad),
                           "--task", "pointmaze", "--episodes", "1"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode != 0 and f"{bad}: refused" in proc.stderr, proc.stderr[-2000:]
    assert not marker.exists()


@pytest.mark.slow  # subprocess smoke of the CLI
def test_evaluate_cli_runs_a_safetensors_student(tmp_path):
    """Bug: ``fmirl-evaluate --policy student.safetensors`` read the file as a .pt2 archive and
    stopped; it now evaluates the rebuilt MLP."""
    from torchrl_fmirl.envs import make_env
    from torchrl_fmirl.modules.student import make_student, student_mean_network

    env = make_env("pointmaze")
    ds, da = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    low, high = env.action_spec.space.low.reshape(-1), env.action_spec.space.high.reshape(-1)
    env.close()
    actor, _ = make_student(ds, da, hidden_sizes=(8,))
    path = export_student(DeployedPolicy(student_mean_network(actor), torch.zeros(ds), torch.ones(ds), low, high),
                          tmp_path / "student.safetensors")
    assert not zipfile.is_zipfile(path) and path.read_bytes()[8:9] == b"{"  # safetensors: u64 length, JSON header
    proc = subprocess.run([sys.executable, str(ROOT / "recipes" / "tools" / "evaluate.py"), "--policy", str(path),
                           "--task", "pointmaze", "--episodes", "1", "--max-steps", "20"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads(proc.stdout.strip().splitlines()[-1])["policy"] == str(path)


@pytest.mark.parametrize("kind", ["ppo", "sac"])
def test_genuine_pt2_students_round_trip(tmp_path, kind):
    """Guard against over-refusal (passes before the fix too): the recipes' real students, whose
    programs carry symbolic batch sizes, pass the new shape check and give the policy's actions."""
    policy = STUDENTS[kind]().eval()
    path = export_student(policy, tmp_path / "student.pt2")
    with zipfile.ZipFile(path) as archive:
        program = json.loads(next(archive.read(n) for n in archive.namelist() if n.endswith("models/model.json")))
    assert "expr_str" in json.dumps(program["graph_module"]["graph"]["tensor_values"])  # the check has work to do
    check_student_file(path)
    student = load_student(path)
    with torch.no_grad():
        for obs in OBSERVATIONS:
            torch.testing.assert_close(student(obs), policy(obs))


@pytest.fixture()
def no_pickle_no_torch_export(monkeypatch):
    """Any use of torch.export.load, torch.load or pickle from here on fails the test."""
    def forbidden(name):
        def call(*args, **kwargs):
            raise AssertionError(f"{name} was called while writing or reading a .safetensors student")
        return call

    monkeypatch.setattr(torch.export, "load", forbidden("torch.export.load"))
    monkeypatch.setattr(torch, "load", forbidden("torch.load"))
    monkeypatch.setattr(pickle, "load", forbidden("pickle.load"))
    monkeypatch.setattr(pickle, "loads", forbidden("pickle.loads"))
    monkeypatch.setattr(pickle, "Unpickler", forbidden("pickle.Unpickler"))


@pytest.mark.parametrize("kind", sorted(STUDENTS))
def test_safetensors_student_round_trips_without_torch_export_or_pickle(tmp_path, kind, no_pickle_no_torch_export):
    """Bug: there was no code-free student format; ``.safetensors`` was written as a torch.export
    program. Now: weights + architecture metadata, rebuilt exactly (bit-identical actions)."""
    from safetensors import safe_open

    policy = STUDENTS[kind]().eval()
    path = export_student(policy, tmp_path / "student.safetensors")
    assert not (tmp_path / "student.safetensors.tmp").exists()
    with safe_open(str(path), framework="pt") as f:  # a real safetensors file, with its architecture
        meta = json.loads(f.metadata()["torchrl_fmirl.student"])
    assert meta["observation_dim"] == DS and meta["action_dim"] == DA
    assert meta["head"] == ("tanh_squash" if kind == "sac" else "mean")
    check_student_file(path)
    rng = torch.get_rng_state()
    student = load_student(path)
    assert torch.equal(torch.get_rng_state(), rng)  # rebuilt without random init: a seeded evaluation is unchanged
    with torch.no_grad():
        for obs in OBSERVATIONS:
            assert torch.equal(student(obs), policy(obs))


def _good_safetensors(tmp_path) -> tuple[dict, dict]:
    from safetensors import safe_open
    from safetensors.torch import load_file

    policy = DeployedPolicy(nn.Sequential(nn.Linear(DS, 4), nn.Tanh(), nn.Linear(4, DA)), torch.zeros(DS),
                            torch.ones(DS), -torch.ones(DA), torch.ones(DA))
    path = export_student(policy, tmp_path / "good.safetensors")
    with safe_open(str(path), framework="pt") as f:
        meta = json.loads(f.metadata()["torchrl_fmirl.student"])
    return meta, load_file(str(path))


def _set(key, value):
    def edit(meta, tensors):
        meta[key] = value
    return edit


def _tensor(key, fn):
    def edit(meta, tensors):
        tensors[key] = fn(tensors[key])
    return edit


def _pop(key, where="meta"):
    def edit(meta, tensors):
        (meta if where == "meta" else tensors).pop(key)
    return edit


def _nan(t):
    t = t.clone()
    t.view(-1)[0] = float("nan")
    return t


BAD_METADATA = [  # (id, edit of (metadata, tensors), the message after "<file>: refused, ")
    ("hidden_sizes negative", _set("hidden_sizes", [4, -1]),
     "metadata field 'hidden_sizes' must be a list of positive integers, got [4, -1]"),
    ("hidden_sizes not a list", _set("hidden_sizes", "4"),
     "metadata field 'hidden_sizes' must be a list of positive integers, got \"4\""),
    ("observation_dim a string", _set("observation_dim", "3"),
     "metadata field 'observation_dim' must be a positive integer, got \"3\""),
    ("action_dim a bool", _set("action_dim", True), "metadata field 'action_dim' must be a positive integer, got true"),
    ("unknown activation", _set("activation", "os.system"),
     "metadata field 'activation' must be one of ['elu', 'gelu', 'relu', 'sigmoid', 'silu', 'tanh'], "
     "got \"os.system\""),
    ("unknown head", _set("head", "eval"), "metadata field 'head' must be one of ['mean', 'tanh_squash']"),
    ("missing head", _pop("head"), "metadata field 'head' is missing"),
    ("unknown field", _set("module", "builtins.eval"), "unknown metadata field 'module'"),
    ("other format version", _set("format_version", 2), "metadata field 'format_version' must be 1, got 2"),
    ("hidden_sizes disagree with the weights", _set("hidden_sizes", [5]),
     "tensor 'mlp.0.weight' must be F32 of shape [5, 3], got F32 [4, 3]"),
    ("a float64 weight", _tensor("mlp.1.weight", lambda t: t.double()),
     "tensor 'mlp.1.weight' must be F32 of shape [2, 4], got F64 [2, 4]"),
    ("a NaN weight", _tensor("mlp.0.weight", _nan), "tensor 'mlp.0.weight' is not finite"),
    ("a NaN action bound", _tensor("action_high", _nan), "tensor 'action_high' has NaN values"),
    ("an inf observation loc", _tensor("obs_loc", lambda t: t + float("inf")), "tensor 'obs_loc' is not finite"),
    ("a zero observation scale", _tensor("obs_scale", torch.zeros_like),
     "tensor 'obs_scale' must be positive (observations are divided by it)"),
    ("action bounds crossed", _tensor("action_low", lambda t: t + 5), "tensor 'action_low' must be <= 'action_high'"),
    ("an extra tensor", lambda meta, tensors: tensors.update(extra=torch.zeros(1)),
     "tensor 'extra' is not part of the student that the metadata describes"),
    ("a missing tensor", _pop("mlp.1.bias", "tensors"),
     "tensor 'mlp.1.bias' is missing from the student that the metadata describes"),
    ("no student metadata", "no metadata", "no 'torchrl_fmirl.student' metadata (not a torchrl_fmirl student)"),
    ("metadata not JSON", "not JSON", "the 'torchrl_fmirl.student' metadata is not JSON"),
]


@pytest.mark.parametrize("edit, message", [c[1:] for c in BAD_METADATA], ids=[c[0] for c in BAD_METADATA])
def test_safetensors_student_with_bad_metadata_gets_a_named_error(tmp_path, edit, message):
    """Bug: a ``.safetensors`` student was not read at all (it was opened as a .pt2 archive);
    now its metadata and tensors are validated and the bad field is named."""
    from safetensors.torch import save_file

    meta, tensors = _good_safetensors(tmp_path)
    raw = {"torchrl_fmirl.student": json.dumps(meta)}
    if edit == "no metadata":
        raw = {"author": "someone"}
    elif edit == "not JSON":
        raw = {"torchrl_fmirl.student": "{'hidden_sizes': __import__('os')}"}
    else:
        edit(meta, tensors)
        raw = {"torchrl_fmirl.student": json.dumps(meta)}
    bad = tmp_path / "bad.safetensors"
    save_file(tensors, str(bad), metadata=raw)
    expected = re.escape(f"{bad}: refused, {message}")
    with pytest.raises(UnsafeStudentError, match=expected):
        check_student_file(bad)
    with pytest.raises(UnsafeStudentError, match=expected):
        load_student(bad)


def test_safetensors_student_that_is_not_a_safetensors_file_is_refused(tmp_path):
    bad = tmp_path / "student.safetensors"
    bad.write_bytes(b"PK\x03\x04 this is a zip, or anything else")
    with pytest.raises(UnsafeStudentError, match=re.escape(f"{bad}: not a safetensors student file (")):
        load_student(bad)


def test_export_to_safetensors_refuses_a_student_that_is_not_a_plain_mlp(tmp_path):
    """Bug: exporting to ``.safetensors`` wrote a torch.export program under that name. Only an
    MLP mean network can be rebuilt from metadata; anything else is a clear error, no file."""
    policy = DeployedPolicy(nn.Sequential(nn.Linear(DS, 4), nn.LayerNorm(4), nn.Linear(4, DA)), torch.zeros(DS),
                            torch.ones(DS), -torch.ones(DA), torch.ones(DA))
    with pytest.raises(ValueError, match=r"activation LayerNorm\(.*export this one as \.pt2 instead"):
        export_student(policy, tmp_path / "student.safetensors")
    assert list(tmp_path.iterdir()) == []
