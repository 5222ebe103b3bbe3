"""Objects: `objects` (prepare an object set) and `preview` (one object's poses, grasps and images)."""

from __future__ import annotations

import io
from collections import Counter
from pathlib import Path

import click

from factory.cli.app import cli
from factory.cli.common import SET_OPTION, LocalPath, complete_spec, load_job
from factory.core.errors import BadInput, NotFound
from factory.core.spec import JobSpec, parse_spec


def with_object_overrides(path: Path, spec: JobSpec, overrides: dict[str, object], seed: int | None) -> JobSpec:
    """The spec with command-line overrides of the objects section (and seed), validated like a spec file."""
    overrides = dict(overrides)
    if "source" in overrides:
        # Switching source drops settings that only the other sources accept, unless given again.
        overrides.setdefault("path", None)
        if overrides["source"] != "procedural":
            overrides["families"] = None
    updated = spec.model_copy(update={"objects": spec.objects.model_copy(update=overrides)})
    if seed is not None:
        updated = updated.model_copy(update={"seed": seed})
    return parse_spec(updated.model_dump(mode="json"), f"{path} with command-line overrides")


@cli.command()
@SET_OPTION
@click.argument("job", required=False, shell_complete=complete_spec("job"))
@click.option("--count", type=int, help="Number of objects (overrides objects.count).")
@click.option("--seed", type=int, help="Job seed (overrides seed).")
@click.option(
    "--source",
    type=click.Choice(["procedural", "directory", "pybullet_random_urdfs"]),
    help="Object source (overrides objects.source).",
)
@click.option("--path", "mesh_dir", help="Mesh directory for --source directory (overrides objects.path).")
@click.option("--out", "out", required=True, type=LocalPath(file_okay=False, path_type=Path), help="Output folder.")
@click.option("--no-progress", is_flag=True, help="Do not show a progress bar.")
def objects(
    job: str | None,
    count: int | None,
    seed: int | None,
    source: str | None,
    mesh_dir: str | None,
    out: Path,
    no_progress: bool,
    sets: tuple[str, ...],
) -> None:
    """Prepare an object set: meshes, catalog.json and a contact sheet (default job: smoke)."""
    # Imported here so that the other commands start without loading the geometry stack.
    from factory.generation.objects import build_catalog

    path, spec = load_job(job, sets)
    given: dict[str, object] = {"count": count, "source": source, "path": mesh_dir}
    overrides = {k: v for k, v in given.items() if v is not None}
    if overrides or seed is not None:
        spec = with_object_overrides(path, spec, overrides, seed)
    from factory.core.storage import OutputStore

    OutputStore(str(out.resolve())).check_writable()  # an unwritable --out before any mesh is prepared
    catalog = build_catalog(spec, out, progress=not no_progress)
    families = Counter(entry.family or "(imported)" for entry in catalog.entries)
    click.echo(f"prepared     {len(catalog.entries)} objects from {spec.objects.source} (seed {spec.seed})")
    click.echo(f"quarantined  {len(catalog.quarantined)}")
    for q in catalog.quarantined:
        click.echo(f"  {q.object_id}: {q.reason}")
    click.echo("families     " + (", ".join(f"{name} {n}" for name, n in sorted(families.items())) or "none"))
    click.echo(f"catalog      {catalog.catalog_path}")
    click.echo(f"meshes       {catalog.meshes_dir}")
    click.echo(f"sheet        {catalog.contact_sheet_path}")


@cli.command()
@SET_OPTION
@click.argument("job", required=False, shell_complete=complete_spec("job"))
@click.option("--object", "object_id", required=True, help="Object id, e.g. p00042 (see catalog.json).")
@click.option("--out", "out", required=True, type=LocalPath(dir_okay=False, path_type=Path), help="PNG to write.")
@click.option("--poses", default=4, show_default=True, help="Most stable poses to show.")
def preview(job: str | None, object_id: str, out: Path, poses: int, sets: tuple[str, ...]) -> None:
    """Render one object's stable poses with its grasps drawn, beside its grasp images, into a PNG."""
    from factory.generation.gripper_mesh import gripper_collision_mesh
    from factory.generation.job_plan import object_rng
    from factory.generation.objects import object_sources, prepare_object
    from factory.generation.preview import preview_image
    from workers.grasps.analysis import analyse_object
    from workers.objects.mesh_prep import MeshError

    path, spec = load_job(job, sets)
    sources = {s.object_id: s for s in object_sources(spec)}
    if object_id not in sources:
        known = ", ".join(list(sources)[:5])
        raise NotFound(f"job {spec.name} has no object {object_id!r} (its objects: {known}, …)")
    source = sources[object_id]
    try:
        prepared, stable = prepare_object(source, spec)
    except MeshError as exc:  # workers' own error: a mesh that a job would quarantine
        raise BadInput(str(exc)) from None
    rng = object_rng(spec.seed, prepared.content_hash)
    gripper_mesh = gripper_collision_mesh(spec)
    analysis = analyse_object(prepared.mesh, spec, rng, poses=stable, gripper_mesh=gripper_mesh)
    image = preview_image(analysis, prepared.mesh, spec, object_id, source.family or "file", max_poses=poses)
    from factory.core.storage import write_file_atomic

    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    write_file_atomic(out, buffer.getvalue())
    click.echo(f"preview of {object_id} ({len(stable)} stable poses, {len(analysis.grasps)} grasps) → {out}")
