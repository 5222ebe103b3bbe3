"""deploy/: the images lint clean with hadolint and install what scripts/setup.sh installs; the KubeRay manifests
validate against KubeRay's pinned CRD schemas and Kubernetes' own schemas; the cluster-launcher configs pass Ray's
own config validation; and each holds the settings the cluster guide (deploy/README.md) promises. No Docker,
Kubernetes or cloud account is needed: these are the checks that can run anywhere."""

from __future__ import annotations

import copy
import gzip
import hashlib
import json
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import kubernetes_validate
import pytest
import yaml

from factory.core.spec import SchedulerSpec, parse_spec
from factory.core.spec_files import read_yaml

REPO = Path(__file__).resolve().parent.parent
DEPLOY = REPO / "deploy"
KUBERAY = DEPLOY / "kuberay"
SCHEMAS = KUBERAY / "schemas"
DOCKERFILES = ["Dockerfile", "Dockerfile.gpu"]
# A folder per step a user applies (kustomize), each with its manifest; site/ is the component of the two values.
STEPS = ["generate", "merge-train", "raycluster"]
MANIFESTS = sorted(
    p.relative_to(KUBERAY).as_posix() for p in KUBERAY.glob("*/*.yaml") if p.name != "kustomization.yaml"
)
LAUNCHER_CONFIGS = ["cluster.yaml", "cluster-aws.yaml", "cluster-gcp.yaml"]
K8S_VERSION = "1.37"  # the newest schemas kubernetes-validate==1.37.0 ships
# What one generation task reserves (bytes): every worker must hold one task per CPU.
TASK_MEMORY = SchedulerSpec.model_fields["memory_per_task_mb"].default * 2**20
HADOLINT = Path(sys.executable).parent / "hadolint"


# --- the images ---------------------------------------------------------------------------------------------------


def _hadolint(path: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(HADOLINT), "--no-color", str(path)], capture_output=True, text=True, timeout=60)


def _instructions(dockerfile: str) -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    joined = re.sub(r"\\\n", " ", "\n".join(ln for ln in dockerfile.splitlines() if not ln.lstrip().startswith("#")))
    return [(m[1].upper(), m[2]) for m in re.finditer(r"^\s*([A-Za-z]+)\s+(.*)$", joined, re.M)]


@pytest.mark.parametrize("name", DOCKERFILES)
def test_dockerfile_lints_clean(name: str) -> None:
    result = _hadolint(DEPLOY / name)
    assert result.returncode == 0 and not result.stdout.strip(), result.stdout + result.stderr


@pytest.mark.parametrize(
    ("old", "new", "rule"),
    [
        ("FROM python:3.11-slim-bookworm", "FROM python", "DL3006"),  # an untagged base image
        ("apt-get install -y --no-install-recommends", "apt-get install -y", "DL3015"),
        ("rm -rf /var/lib/apt/lists/*", "true", "DL3009"),  # apt lists left in the layer
    ],
)
def test_hadolint_fails_on_a_real_lint_error(tmp_path: Path, old: str, new: str, rule: str) -> None:
    text = (DEPLOY / "Dockerfile").read_text()
    assert old in text
    broken = tmp_path / "Dockerfile"
    broken.write_text(text.replace(old, new))
    result = _hadolint(broken)
    assert result.returncode != 0 and rule in result.stdout, result.stdout


@pytest.mark.parametrize("name", DOCKERFILES)
def test_image_runs_as_a_numeric_non_root_user(name: str) -> None:
    users = [args for op, args in _instructions((DEPLOY / name).read_text()) if op == "USER"]
    uid = users[-1].split(":")[0]
    assert uid.isdigit() and int(uid) != 0  # numeric: Kubernetes' runAsNonRoot can check it


@pytest.mark.parametrize("name", DOCKERFILES)
def test_image_installs_what_setup_sh_installs(name: str) -> None:
    """scripts/setup.sh's system libraries, and its locks in hash-checking mode: pip and pyrender first, then the
    runtime lock (not the dev lock: no test tools in an image)."""
    setup = (REPO / "scripts" / "setup.sh").read_text()
    system_libs = re.search(r"^system=\((.+)\)$", setup, re.M)
    assert system_libs is not None
    instructions = _instructions((DEPLOY / name).read_text())
    runs = " ".join(args for op, args in instructions if op == "RUN")
    assert set(system_libs[1].split()) <= set(runs.split())
    copies = [args for op, args in instructions if op == "COPY"]
    assert any(args.startswith("requirements.lock requirements-nodeps.lock ") for args in copies)
    first = runs.index("pip install --require-hashes --no-deps -r requirements-nodeps.lock")
    assert re.search(r"pip install --require-hashes --no-deps [^&]*-r \S*requirements\S*\.lock", runs[first + 1 :])
    assert "requirements-dev.lock" not in runs and "pyrender==" not in runs and '"pip>=' not in runs


@pytest.mark.parametrize("name", DOCKERFILES)
def test_every_install_in_an_image_checks_hashes(name: str) -> None:
    """Every pip install of a dependency is in hash-checking mode from a lock; only the project itself (an editable
    install of the copied tree, no download) is not."""
    runs = " && ".join(args for op, args in _instructions((DEPLOY / name).read_text()) if op == "RUN")
    installs = [c.strip() for c in re.split(r"&&|;", runs) if re.search(r"\bpip install\b", c)]
    assert installs
    for command in installs:
        assert (
            "--require-hashes" in command
            and re.search(r"-r \S+\.lock", command)
            or command.endswith("pip install --no-deps -e .")
        ), command


def test_gpu_image_declares_the_cuda_version_of_its_locked_wheels() -> None:
    """The image's CUDA requirement is that of requirements-gpu.lock's CUDA runtime wheel (test_lock checks the lock
    itself), and it renders through EGL with the driver's graphics libraries."""
    cuda_runtime = re.search(
        r"^nvidia-cuda-runtime(?:-cu\d+)?==(\S+)", (REPO / "requirements-gpu.lock").read_text(), re.M
    )
    assert cuda_runtime is not None
    dockerfile = (DEPLOY / "Dockerfile.gpu").read_text()
    declared = re.search(r"^ARG CUDA_VERSION=(\d+\.\d+)$", dockerfile, re.M)
    assert declared and cuda_runtime[1].startswith(declared[1] + ".")
    env = " ".join(args for op, args in _instructions(dockerfile) if op == "ENV")
    assert "PYOPENGL_PLATFORM=egl" in env and "graphics" in env and 'NVIDIA_REQUIRE_CUDA="cuda>=$CUDA_VERSION"' in env
    copies = [args for op, args in _instructions(dockerfile) if op == "COPY"]
    assert "requirements.lock requirements-nodeps.lock requirements-gpu.lock ./" in copies


def test_dockerignore_keeps_environment_outputs_and_git_out_of_the_context() -> None:
    ignored = {ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines() if not ln.startswith("#")}
    assert {".venv", "out", ".git"} <= ignored


def _readme_outputs(text: str) -> list[str]:
    """Every path a `factory` command in the bash blocks of ``text`` writes: after --out, --dataset, --train-out,
    export's OUT argument, and a shell redirection."""
    outputs = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.splitlines():
            words = shlex.split(line.split("  #")[0], comments=True)
            if not words or words[0] != "factory":
                continue
            for i, word in enumerate(words):
                if word in ("--out", "--dataset", "--train-out", ">") and i + 1 < len(words):
                    outputs.append(words[i + 1])
            if words[1:2] == ["export"]:
                outputs.append([w for w in words[2:] if not w.startswith("-") and w not in ("gqcnn", "parquet")][1])
    return outputs


def test_the_readmes_commands_write_only_under_out() -> None:
    """What README.md's commands make stays under out/, which git and the Docker context ignore: outputs in the
    repository root broke `ray job submit --working-dir .` (a 207 MB run folder over Ray's 100 MB upload limit)."""
    ignored = {ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines() if not ln.startswith("#")}
    assert "out" in ignored and "out/" in (REPO / ".gitignore").read_text().splitlines()
    outputs = _readme_outputs((REPO / "README.md").read_text())
    assert len(outputs) >= 12  # the parse finds the commands (14 when written)
    outside = [o for o in outputs if not o.startswith("out/")]
    assert outside == [], f"README commands writing outside out/: {outside}"


def test_the_readmes_job_spec_and_spec_names_are_real(tmp_path: Path) -> None:
    """README.md's YAML job spec reads (through the spec files' own loader) and validates, and every built-in spec
    it names is one `factory jobs` lists (jobs/*.yaml)."""
    readme = (REPO / "README.md").read_text()
    blocks = re.findall(r"```yaml\n(.*?)```", readme, re.S)
    assert blocks
    for i, block in enumerate(blocks):
        path = tmp_path / f"spec{i}.yaml"
        path.write_text(block)
        parse_spec(read_yaml(path), str(path))
    built_in = {p.stem for p in (REPO / "jobs").glob("*.yaml")}
    named = set(re.findall(r"`([a-z0-9-]+)\.yaml`", readme)) - {"train"}  # a run folder's train.yaml
    assert named and named <= built_in, named - built_in
    assert built_in <= named, f"built-in specs the README does not name: {built_in - named}"


# --- KubeRay ------------------------------------------------------------------------------------------------------


def _strict(schema: Any) -> Any:
    """``schema`` where an object that lists its properties rejects others, as the API server's strict field validation
    does (plain JSON Schema allows unknown fields). Walks only the positions that hold schemas."""
    if not isinstance(schema, dict):
        return schema  # `additionalProperties: false`
    out = dict(schema)
    for key in ("items", "additionalProperties", "not"):
        if key in out:
            out[key] = _strict(out[key])
    for key in ("anyOf", "allOf", "oneOf"):
        if key in out:
            out[key] = [_strict(s) for s in out[key]]
    for key in ("properties", "patternProperties"):
        if key in out:
            out[key] = {name: _strict(s) for name, s in out[key].items()}
    open_ended = "additionalProperties" in out or out.get("x-kubernetes-preserve-unknown-fields")
    if "properties" in out and not open_ended:
        out["additionalProperties"] = False
    return out


def _pinned_schema(plural: str) -> dict[str, Any]:
    with gzip.open(SCHEMAS / f"{plural}.v1.schema.json.gz") as f:
        return _strict(json.load(f))


CRD_SCHEMAS = {"RayCluster": _pinned_schema("rayclusters"), "RayJob": _pinned_schema("rayjobs")}


def _documents(name: str) -> list[dict[str, Any]]:
    return [d for d in yaml.safe_load_all((KUBERAY / name).read_text()) if d]


def _cluster_spec(doc: dict[str, Any]) -> dict[str, Any]:
    return doc["spec"]["rayClusterSpec"] if doc["kind"] == "RayJob" else doc["spec"]


def _pod_templates(doc: dict[str, Any]) -> list[dict[str, Any]]:
    spec = _cluster_spec(doc)
    return [spec["headGroupSpec"]["template"]] + [g["template"] for g in spec.get("workerGroupSpecs", [])]


def validate_manifest(doc: dict[str, Any]) -> None:
    """Raises a jsonschema or kubernetes_validate ValidationError naming what is wrong: a KubeRay resource against the
    pinned CRD schema and each of its pod templates against Kubernetes' PodTemplate, any other object against its
    Kubernetes schema (strict: unknown fields are errors)."""
    if doc["apiVersion"] == "ray.io/v1":
        jsonschema.Draft4Validator(CRD_SCHEMAS[doc["kind"]]).validate(doc)
        for template in _pod_templates(doc):
            wrapped = {"apiVersion": "v1", "kind": "PodTemplate", "metadata": {"name": "t"}, "template": template}
            kubernetes_validate.validate(wrapped, K8S_VERSION, strict=True)
    else:
        kubernetes_validate.validate(doc, K8S_VERSION, strict=True)


def test_pinned_schemas_are_the_recorded_files() -> None:
    readme = (SCHEMAS / "README.md").read_text()
    for path in SCHEMAS.glob("*.schema.json.gz"):
        row = re.search(rf"^\| `{re.escape(path.name)}` \|.*\| `([0-9a-f]{{64}})` \|$", readme, re.M)
        assert row is not None, f"{path.name} is not recorded in schemas/README.md"
        assert hashlib.sha256(path.read_bytes()).hexdigest() == row[1], f"{path.name} differs from the recorded file"


@pytest.mark.parametrize("name", MANIFESTS)
def test_manifest_validates(name: str) -> None:
    docs = _documents(name)
    assert docs
    for doc in docs:
        validate_manifest(doc)


def _step_manifest(step: str) -> str:
    (path,) = [p for p in (KUBERAY / step).glob("*.yaml") if p.name != "kustomization.yaml"]
    return f"{step}/{path.name}"


def test_every_manifest_is_applied_by_one_step() -> None:
    """The steps' kustomizations name every manifest: each its own, and all of them the common objects and site."""
    applied = ["common/common.yaml"]
    for step in STEPS:
        kustomization = yaml.safe_load((KUBERAY / step / "kustomization.yaml").read_text())
        manifest = _step_manifest(step)
        assert kustomization["resources"] == ["../common", manifest.split("/")[1]]
        assert kustomization["components"] == ["../site"]
        applied.append(manifest)
    assert sorted(applied) == MANIFESTS


KUBECTL = shutil.which("kubectl")


@pytest.mark.skipif(KUBECTL is None, reason="kubectl is not installed: its built-in kustomize builds the steps")
@pytest.mark.parametrize("step", STEPS)
def test_a_step_built_by_kustomize_is_its_manifests_with_the_site_values(step: str, tmp_path: Path) -> None:
    """kubectl's own kustomize builds a step, with the site's two values set, into exactly what the manual route
    gives: the step's manifest and the common objects with REGISTRY replaced and the output URL in the entrypoint
    (text substitution, independent of kustomize), no placeholder left, and the site's ConfigMap never applied."""
    registry, out = "registry.example.com/lab", "s3://lab-data/factory/run-7"
    root = tmp_path / "kuberay"
    shutil.copytree(KUBERAY, root, ignore=shutil.ignore_patterns("schemas"))
    site = yaml.safe_load((root / "site" / "kustomization.yaml").read_text())
    site["images"][0]["newName"] = f"{registry}/grasp-factory"
    site["configMapGenerator"][0]["literals"] = [f"out={out}"]
    (root / "site" / "kustomization.yaml").write_text(yaml.safe_dump(site))
    assert KUBECTL is not None
    built_text = subprocess.run(
        [KUBECTL, "kustomize", str(root / step)], check=True, capture_output=True, text=True
    ).stdout
    built = [d for d in yaml.safe_load_all(built_text) if d]
    expected = []
    for name in ("common/common.yaml", _step_manifest(step)):
        text = (KUBERAY / name).read_text()
        text = text.replace("s3://BUCKET/grasp-factory/dexnet2", out).replace("REGISTRY", registry)
        expected += [d for d in yaml.safe_load_all(text) if d]

    def key(doc: dict[str, Any]) -> tuple[str, str]:
        return doc["kind"], doc["metadata"]["name"]

    assert sorted(built, key=key) == sorted(expected, key=key)
    assert "REGISTRY" not in built_text and "BUCKET" not in built_text
    assert "ConfigMap" not in {d["kind"] for d in built}


def _generate_job() -> dict[str, Any]:
    return copy.deepcopy(_documents("generate/rayjob-generate.yaml")[0])


@pytest.mark.parametrize(
    "break_it",
    [
        lambda d: d["spec"].update(shutdownAfterJobFinish=True),  # a misspelt RayJob field
        lambda d: d["spec"]["rayClusterSpec"]["workerGroupSpecs"][0].update(replicas="4"),  # a wrong type
        lambda d: d["spec"]["rayClusterSpec"]["authOptions"].update(mode="on"),  # not one of KubeRay's modes
        lambda d: d["spec"]["rayClusterSpec"]["headGroupSpec"].pop("template"),  # a required field missing
    ],
    ids=["misspelt-field", "wrong-type", "bad-enum", "missing-template"],
)
def test_crd_schema_catches_a_wrong_ray_field(break_it) -> None:
    doc = _generate_job()
    break_it(doc)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.Draft4Validator(CRD_SCHEMAS["RayJob"]).validate(doc)


def test_kubernetes_schema_catches_a_wrong_pod_template_field() -> None:
    """Independently of KubeRay's copy of the pod schema: Kubernetes' own PodTemplate rejects a misspelt container
    field and a port given as a string (its schema does not check a quantity's spelling: _quantity_bytes does)."""
    for field, value in (("resource", {}), ("ports", [{"containerPort": "8265"}])):
        template = copy.deepcopy(_pod_templates(_generate_job())[1])
        template["spec"]["containers"][0][field] = value
        wrapped = {"apiVersion": "v1", "kind": "PodTemplate", "metadata": {"name": "t"}, "template": template}
        with pytest.raises(kubernetes_validate.ValidationError):
            kubernetes_validate.validate(wrapped, K8S_VERSION, strict=True)


def test_kubernetes_schema_catches_a_wrong_core_object_field() -> None:
    policy = copy.deepcopy(next(d for d in _documents("common/common.yaml") if d["kind"] == "NetworkPolicy"))
    policy["spec"]["policyType"] = ["Ingress"]
    with pytest.raises(kubernetes_validate.ValidationError):
        validate_manifest(policy)


def _ray_resources() -> list[dict[str, Any]]:
    return [d for name in MANIFESTS for d in _documents(name) if d["apiVersion"] == "ray.io/v1"]


def test_every_ray_cluster_uses_token_authentication_and_no_public_service() -> None:
    resources = _ray_resources()
    assert {d["kind"] for d in resources} == {"RayCluster", "RayJob"}
    for doc in resources:
        spec = _cluster_spec(doc)
        assert spec["authOptions"]["mode"] == "token", doc["metadata"]["name"]
        assert spec["headGroupSpec"]["serviceType"] == "ClusterIP", doc["metadata"]["name"]
        for template in _pod_templates(doc):
            # The label networkpolicy's selector (common.yaml) keeps Ray's ports to.
            assert template["metadata"]["labels"]["app.kubernetes.io/part-of"] == "grasp-factory"
            assert template["spec"]["securityContext"]["runAsNonRoot"] is True


def _restricted(context: dict[str, Any] | None, where: str) -> None:
    """A container's securityContext as the Pod Security Standard "restricted" requires (the pod's gives the user
    and the seccomp profile)."""
    assert context is not None, f"{where}: no securityContext"
    assert context.get("allowPrivilegeEscalation") is False, where
    assert context.get("capabilities", {}).get("drop") == ["ALL"], where


def test_every_container_kuberay_runs_is_restricted_and_every_ray_pod_has_a_shared_memory_volume() -> None:
    """The Ray containers, the autoscaler KubeRay adds to an autoscaling head and a RayJob's submitter: a namespace
    under the "restricted" Pod Security Standard admits every pod; Ray's object store gets a /dev/shm of its own."""
    for doc in _ray_resources():
        name, spec = doc["metadata"]["name"], _cluster_spec(doc)
        for template in _pod_templates(doc):
            for container in template["spec"]["containers"]:
                _restricted(container.get("securityContext"), f"{name}: {container['name']}")
                mounts = {m["mountPath"]: m["name"] for m in container.get("volumeMounts", [])}
                volumes = {v["name"]: v for v in template["spec"].get("volumes", [])}
                assert "/dev/shm" in mounts, f"{name}: {container['name']} has no /dev/shm volume"
                assert volumes[mounts["/dev/shm"]]["emptyDir"]["medium"] == "Memory", name
        if spec.get("enableInTreeAutoscaling"):
            _restricted(spec.get("autoscalerOptions", {}).get("securityContext"), f"{name}: autoscaler")
        if doc["kind"] == "RayJob":
            submitter = doc["spec"]["submitterPodTemplate"]
            assert submitter["spec"]["securityContext"]["runAsNonRoot"] is True, name
            assert submitter["metadata"]["labels"]["app.kubernetes.io/part-of"] == "grasp-factory", name
            for container in submitter["spec"]["containers"]:
                _restricted(container.get("securityContext"), f"{name}: submitter")


def test_the_network_policy_admits_the_operator_however_it_was_installed() -> None:
    (policy,) = [d for d in _documents("common/common.yaml") if d["kind"] == "NetworkPolicy"]
    labels = [
        peer["podSelector"]["matchLabels"]["app.kubernetes.io/name"]
        for rule in policy["spec"]["ingress"]
        for peer in rule["from"]
        if "namespaceSelector" in peer
    ]
    assert sorted(labels) == ["kuberay", "kuberay-operator"]  # kustomize's install, Helm's


def _quantity_bytes(q: str) -> int:
    units = {"Ki": 2**10, "Mi": 2**20, "Gi": 2**30, "Ti": 2**40, "k": 10**3, "M": 10**6, "G": 10**9}
    m = re.fullmatch(r"(\d+)([A-Za-z]*)", q)
    assert m is not None and (m[2] in units or not m[2]), q
    return int(m[1]) * units.get(m[2], 1)


def test_workers_hold_one_task_per_cpu() -> None:
    """Ray's memory resource on a KubeRay worker is its memory limit: it must fit cpus x the per-task reservation,
    or Ray leaves CPUs idle."""
    for doc in _ray_resources():
        for group in _cluster_spec(doc).get("workerGroupSpecs", []):
            limits = group["template"]["spec"]["containers"][0]["resources"]["limits"]
            assert _quantity_bytes(limits["memory"]) >= int(limits["cpu"]) * TASK_MEMORY, group["groupName"]


def _factory_command(entrypoint: str) -> tuple[str, list[str]]:
    args = shlex.split(entrypoint)
    assert args[0] == "factory"
    return args[1], args[2:]


def _parses(command: str, args: list[str]) -> dict[str, Any]:
    """The options the factory's CLI parses from ``args`` (a usage error fails the test)."""
    from factory.cli import cli

    return cli.commands[command].make_context(command, list(args)).params


def test_generate_job_runs_the_full_spec_into_the_object_store_and_shuts_down() -> None:
    job = _generate_job()
    command, args = _factory_command(job["spec"]["entrypoint"])
    params = _parses(command, args)
    assert command == "run" and params["address"] == "auto" and params["out"].startswith("s3://")
    assert (REPO / Path(params["job"]).relative_to("/opt/grasp-factory")).is_file()  # the image's copy of jobs/
    assert job["spec"]["shutdownAfterJobFinishes"] is True


def test_merge_train_job_merges_the_generated_output_and_trains_on_the_gpu() -> None:
    generated = _parses(*_factory_command(_generate_job()["spec"]["entrypoint"]))["out"]
    job = next(d for d in _documents("merge-train/rayjob-merge-train.yaml") if d["kind"] == "RayJob")
    command, args = _factory_command(job["spec"]["entrypoint"])
    params = _parses(command, args)
    assert command == "merge" and params["uri"] == generated and params["device"] == "cuda"
    assert job["spec"]["shutdownAfterJobFinishes"] is True and job["spec"]["entrypointNumGpus"] == 1
    # merge and train write local folders: both on the mounted volume of the GPU worker, where the entrypoint runs.
    (worker,) = job["spec"]["rayClusterSpec"]["workerGroupSpecs"]
    container = worker["template"]["spec"]["containers"][0]
    assert container["resources"]["limits"]["nvidia.com/gpu"] == "1"
    mounts = [m["mountPath"] for m in container["volumeMounts"]]
    for folder in (params["dataset_dir"], params["train_out"]):
        assert any(Path(folder).is_relative_to(m) for m in mounts if m != "/dev/shm"), folder


# --- the Ray cluster launcher -------------------------------------------------------------------------------------


def _launcher(name: str) -> dict[str, Any]:
    return yaml.safe_load((DEPLOY / name).read_text())


def _ray_validate(config: dict[str, Any]) -> dict[str, Any]:
    """What `ray up` checks before it contacts a provider: Ray's defaults for the provider filled in, then Ray's
    schema (ray-schema.json) and its consistency checks."""
    from ray.autoscaler._private.util import prepare_config, validate_config

    prepared = prepare_config(copy.deepcopy(config))
    validate_config(prepared)
    return prepared


@pytest.mark.parametrize("name", LAUNCHER_CONFIGS)
def test_launcher_config_passes_rays_validation(name: str) -> None:
    prepared = _ray_validate(_launcher(name))
    assert prepared["provider"]["type"] == {"cluster.yaml": "local"}.get(name, name[8:11])


@pytest.mark.parametrize(
    "break_it",
    [
        lambda c: c.update(rsync_excludes=[".venv/"]),  # a misspelt top-level field
        lambda c: c.update(max_workers="8"),  # a wrong type
        lambda c: c["available_node_types"]["worker"].pop("resources"),  # a node type without resources
    ],
    ids=["misspelt-field", "wrong-type", "missing-resources"],
)
def test_rays_validation_catches_a_wrong_launcher_field(break_it) -> None:
    config = _launcher("cluster-aws.yaml")
    break_it(config)
    with pytest.raises(jsonschema.ValidationError):
        _ray_validate(config)


def _ray_commands(config: dict[str, Any], key: str) -> list[str]:
    return [" ".join(c.split()) for c in config[key] if re.search(r"\bray (start|stop)\b", c)]


@pytest.mark.parametrize("name", LAUNCHER_CONFIGS)
def test_launcher_config_keeps_the_security_and_upload_promises(name: str) -> None:
    config = _launcher(name)
    head = _ray_commands(config, "head_start_ray_commands")
    workers = _ray_commands(config, "worker_start_ray_commands")
    for command in head + workers:
        assert re.search(r"(^|[ ;])~/grasp-factory/\.venv/bin/ray (start|stop)\b", command), command  # the venv's Ray
    (head_start,) = (c for c in head if "ray start" in c)
    (worker_start,) = (c for c in workers if "ray start" in c)
    for command in (head_start, worker_start):
        assert "RAY_AUTH_MODE=token " in command, command
    assert "--dashboard-host=127.0.0.1" in head_start
    assert "--autoscaling-config=~/ray_bootstrap_config.yaml" in head_start  # the autoscaler runs on the head
    assert {".venv/", "out/"} <= set(config["rsync_exclude"]) and ".gitignore" in config["rsync_filter"]
    # Every mount in the SSH user's home (writable without sudo), the token among them.
    assert all(target.startswith("~/") for target in config["file_mounts"])
    assert config["file_mounts"]["~/.ray/auth_token"] == "~/.ray/auth_token"
    assert any("bash scripts/setup.sh" in c for c in config["setup_commands"])


@pytest.mark.parametrize("name", ["cluster-aws.yaml", "cluster-gcp.yaml"])
def test_cloud_workers_hold_one_task_per_cpu(name: str) -> None:
    worker = _launcher(name)["available_node_types"]["worker"]["resources"]
    assert worker["memory"] >= worker["CPU"] * TASK_MEMORY
