"""Running a job: a spawn-started local process pool (default) or Ray tasks, with resume and one progress bar.

* ``local``: ``multiprocessing`` with the spawn start method (a fork after Dr.Jit has rendered would run on one
  thread), each worker's Dr.Jit thread count set in its initializer, and workers recycled every
  ``recycle_after`` shards with ``Pool(maxtasksperchild=...)`` (``ProcessPoolExecutor(max_tasks_per_child=...)``
  hangs on Python 3.11, CPython gh-115634).
* ``ray``: the same :func:`marsopnav.datasets.worker.render_shard` as Ray tasks; on a cluster the output directory
  must be on storage every node sees.

The driver alone writes the manifest, after each finished shard. Resume (``--resume``) removes partial files,
checks every listed shard against the manifest's sha256 (a same-size corruption is caught; hashing is cheap next to
a render) and renders again what differs or is gone, adopts finished shards that the manifest missed (killed
between the rename and the manifest update) after checking them, rebuilds a deleted manifest from the job carried
in the shards' metadata, and renders what is left.
"""

from __future__ import annotations

import os
import queue as _queue
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from marsopnav.scenes.errors import DataError, UserInputError

from .jobspec import JobSpec
from .shards import (
    MANIFEST,
    PARTIAL_RE,
    SHARD_RE,
    ShardError,
    new_manifest,
    read_manifest,
    sha256_file,
    shard_files,
    summarize_counts,
    write_manifest,
)
from .worker import init_process, render_shard, render_shard_task, shard_stats

ENGINES = ("local", "ray")


class RunError(UserInputError):
    """A job that cannot start as asked (a bad option or directory); the message says why and what to do."""


class RunFailed(DataError):
    """A job that failed while running (a shard write, a worker): finished shards are intact, resume completes it."""


@dataclass
class RunSummary:
    directory: Path
    shards_rendered: int
    samples_rendered: int
    elapsed_s: float
    counts: dict
    complete: bool


def _prepare(spec: JobSpec, out: Path, resume: bool) -> tuple[dict, list[int], list[str]]:
    """Check the directory, load or create the manifest, and list the shards still to render."""
    notes: list[str] = []
    job_json, sha = spec.to_json(), spec.fingerprint
    if out.exists() and not out.is_dir():
        raise RunError(f"--out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    entries = [p for p in out.iterdir()]
    try:
        manifest = read_manifest(out)
    except ShardError as exc:
        raise RunError(f"{exc}; move it away to start over, or restore it") from None
    if not resume:
        if entries:
            what = "a manifest" if manifest else f"{len(entries)} entries"
            raise RunError(
                f"--out {out} is not empty ({what}); add --resume to complete that job, or choose an empty directory"
            )
        manifest = new_manifest(job_json, sha, spec.job.n_samples, spec.job.n_shards)
        write_manifest(out, manifest)
        return manifest, list(range(spec.job.n_shards)), notes
    if manifest is None:
        found = [p for p in entries if SHARD_RE.match(p.name)]
        if found:
            others = sorted({_shard_job(p) for p in found} - {sha, ""})  # unreadable ones are rendered again
            if others:
                raise RunError(
                    f"{out} has shards of another job (job_sha256 {others[0][:12]}...) and no {MANIFEST}; "
                    "resume with the same job file, presets and --set options, or choose another directory"
                )
            notes.append(f"{MANIFEST} is missing: rebuilding it from the {len(found)} shards, which carry this job")
        else:
            notes.append(f"no job to resume in {out}: starting it there")
        manifest = new_manifest(job_json, sha, spec.job.n_samples, spec.job.n_shards)
    elif manifest.get("job_sha256") != sha:
        raise RunError(
            f"{out} holds another job (job_sha256 {manifest.get('job_sha256', '?')[:12]}..., this job {sha[:12]}...); "
            "resume with the same job file, presets and --set options, or choose another directory"
        )
    for p in entries:
        if PARTIAL_RE.match(p.name) or p.name.startswith(f".{MANIFEST}.partial-"):
            p.unlink()
            notes.append(f"removed partial file {p.name}")
    shards = manifest["shards"]
    for name, entry in list(shards.items()):
        path = out / name
        if not path.exists():
            notes.append(f"{name} is missing: rendering it again")
            del shards[name]
        elif path.stat().st_size != entry["bytes"] or sha256_file(path) != entry["sha256"]:
            notes.append(f"{name} differs from its sha256 in the manifest: rendering it again")
            path.unlink()
            del shards[name]
    for path in shard_files(out):
        if path.name in shards:
            continue
        entry = _adopt(path, spec)
        if entry is None:
            notes.append(f"{path.name} is not a finished shard of this job: rendering it again")
            path.unlink()
        else:
            shards[path.name] = entry
            notes.append(f"adopted finished shard {path.name}")
    done = {e["index"] for e in shards.values()}
    write_manifest(out, manifest)
    return manifest, [k for k in range(spec.job.n_shards) if k not in done], notes


def _shard_job(path: Path) -> str:
    """The job fingerprint in a shard's metadata ("" when unreadable)."""
    try:
        meta = pq.read_schema(path).metadata or {}
    except (OSError, pa.ArrowException):
        return ""
    return meta.get(b"marsopnav.job_sha256", b"").decode()


def _adopt(path: Path, spec: JobSpec) -> dict | None:
    """A manifest entry for a shard file on disk if it is a complete shard of this job, else None."""
    m = SHARD_RE.match(path.name)
    index = int(m.group(1))
    expected = len(range(index * spec.job.shard_size, min((index + 1) * spec.job.shard_size, spec.job.n_samples)))
    try:
        pf = pq.ParquetFile(path)
        meta = {k.decode(): v.decode() for k, v in (pf.schema_arrow.metadata or {}).items()}
        if meta.get("marsopnav.job_sha256") != spec.fingerprint or pf.metadata.num_rows != expected:
            return None
        cols = ["valid", "in_shadow", "disk_in_frame", "lit_disk_visible", "episode", "orbit_attempts"]
        rows = pf.read(columns=cols).to_pylist()
    except (pa.ArrowInvalid, KeyError):  # not a complete shard of this layout: render it again
        return None
    except OSError as exc:
        raise RunFailed(f"cannot read {path}: {exc}; fix the storage and resume again") from None
    commit = meta.get("marsopnav.code_commit", "unknown")  # the shard's own, as write_shard recorded it
    return {
        "file": path.name,
        "index": index,
        "rows": expected,
        "sha256": sha256_file(path),
        "bytes": path.stat().st_size,
        "code_commit": None if commit == "unknown" else commit,
        "stats": dict(shard_stats(rows), render_s=0.0),
    }


def _human_bytes(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.3g} {unit}"
        n /= 1000.0


def _human_time(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def expected_size_note(entry: dict, n_samples: int, todo_samples: int, parallel: int) -> str:
    """One line after the first finished shard: the dataset's expected size on disk and the time still to go,
    extrapolated from that shard's bytes and render time per sample over ``parallel`` workers."""
    per_sample_bytes = entry["bytes"] / entry["rows"]
    per_sample_s = entry.get("stats", {}).get("render_s", 0.0) / entry["rows"]
    remaining = max(todo_samples - entry["rows"], 0) * per_sample_s / max(parallel, 1)
    return (
        f"first shard: {entry['rows']} samples in {_human_bytes(entry['bytes'])}; the dataset of {n_samples} "
        f"samples will take about {_human_bytes(per_sample_bytes * n_samples)} and {_human_time(remaining)} more"
    )


def default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def run_job(
    spec: JobSpec,
    out: Path,
    workers: int | None = None,
    engine: str = "local",
    resume: bool = False,
    ray_address: str | None = None,
    threads_per_worker: int | None = None,
    recycle_after: int = 8,
    progress: bool = True,
    on_note=print,
    ray_timeout_s: float = 30.0,
) -> RunSummary:
    """Render the job into ``out`` (see the module docstring); raises :class:`RunError` on a refusal or failure."""
    if engine not in ENGINES:
        raise RunError(f"--engine {engine!r}: expected one of {', '.join(ENGINES)}")
    out = Path(out)
    for flag, value in (("--workers", workers), ("--threads-per-worker", threads_per_worker)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
            raise RunError(f"{flag} {value!r}: need an integer of at least 1")
    workers = workers or default_workers()
    threads = threads_per_worker or max(1, (os.cpu_count() or 1) // workers)
    if engine == "ray" and ray_address:
        _check_reachable(ray_address, ray_timeout_s)
    manifest, todo, notes = _prepare(spec, out, resume)
    for n in notes:
        on_note(n)
    job_json, base_dir = spec.to_json(), str(spec.base_dir)
    todo_samples = sum(
        len(range(k * spec.job.shard_size, min((k + 1) * spec.job.shard_size, spec.job.n_samples))) for k in todo
    )
    t0 = time.perf_counter()
    bar = _Progress(spec.job.n_samples, spec.job.n_samples - todo_samples, enabled=progress, on_note=on_note)
    first = []

    def finished(entry: dict) -> None:
        manifest["shards"][entry["file"]] = entry
        manifest["counts"] = summarize_counts(manifest)
        manifest["complete"] = len(manifest["shards"]) == spec.job.n_shards
        write_manifest(out, manifest)
        if engine == "ray":
            bar.advance(entry["rows"])
        if not first:
            first.append(entry)
            bar.note(expected_size_note(entry, spec.job.n_samples, todo_samples, min(workers, len(todo))))

    try:
        if todo:
            if engine == "local":
                _run_local(job_json, base_dir, todo, out, workers, threads, recycle_after, bar, finished)
            else:
                _run_ray(job_json, base_dir, todo, out, workers, threads, ray_address, finished)
    finally:
        bar.close()
    manifest["counts"] = summarize_counts(manifest)
    manifest["complete"] = len(manifest["shards"]) == spec.job.n_shards
    write_manifest(out, manifest)
    return RunSummary(out, len(todo), todo_samples, time.perf_counter() - t0, manifest["counts"], manifest["complete"])


def _run_local(job_json, base_dir, todo, out, workers, threads, recycle_after, bar, finished) -> None:
    import multiprocessing as mp

    # Even one worker runs in a spawned process, so the driver never initializes Dr.Jit itself.
    ctx = mp.get_context("spawn")
    with ctx.Manager() as manager:
        q = manager.Queue()
        stop = threading.Event()

        def drain():
            while not stop.is_set():
                try:
                    bar.advance(q.get(timeout=0.2))
                except _queue.Empty:
                    continue
                except (EOFError, OSError):
                    return

        reader = threading.Thread(target=drain, daemon=True)
        reader.start()
        pool = ctx.Pool(
            processes=workers, initializer=init_process, initargs=(threads, q, True), maxtasksperchild=recycle_after
        )
        try:
            tasks = [(job_json, base_dir, k, str(out)) for k in todo]
            for entry in pool.imap_unordered(render_shard_task, tasks):
                finished(entry)
            pool.close()
            pool.join()
        except BaseException as exc:
            pool.terminate()
            pool.join()
            if isinstance(exc, OSError):
                raise RunFailed(
                    f"writing a shard in {out} failed: {exc.strerror or exc}; finished shards are intact, "
                    "fix the cause and run again with --resume"
                ) from None
            raise
        finally:
            stop.set()
            reader.join(timeout=2)


#: HTTP/2's client connection preface and an empty SETTINGS frame (RFC 9113 sections 3.4 and 6.5).
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


def speaks_http2(sock: socket.socket, timeout_s: float) -> bool:
    """Whether the server on ``sock`` answers an HTTP/2 preface with a SETTINGS frame, as every gRPC server (Ray's
    GCS and its client server among them) must (RFC 9113 section 3.4): a cheap test that a listening port is not
    some other service, which ``ray.init`` would otherwise retry against for minutes."""
    sock.settimeout(timeout_s)
    try:
        sock.sendall(_HTTP2_PREFACE)
        header = b""
        while len(header) < 9:
            chunk = sock.recv(9 - len(header))
            if not chunk:
                return False
            header += chunk
    except OSError:
        return False
    return header[3] == 4  # the frame header's type byte: 0x4 = SETTINGS


def _check_reachable(address: str, timeout_s: float) -> None:
    """Fail within about ``timeout_s`` naming ``address`` when no Ray cluster answers there: nothing listens, or
    what listens does not speak gRPC (Ray itself retries for minutes in both cases)."""
    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise RunError(f"--ray-address {address!r}: expected HOST:PORT (or ray://HOST:PORT, or auto)")
    try:
        sock = socket.create_connection((host, int(port)), timeout=timeout_s)
    except OSError as exc:
        raise RunError(
            f"--ray-address {address}: no Ray cluster answers there within {timeout_s:g} s "
            f"({exc.strerror or exc}); start one with `ray start --head` or leave the option out"
        ) from None
    with sock:
        if not speaks_http2(sock, timeout_s):
            raise RunError(
                f"--ray-address {address}: something listens there but it is not a Ray cluster (no gRPC answer "
                f"within {timeout_s:g} s); give the head's GCS address (`ray start --head` prints it) or ray://HOST:PORT"
            )


def _ray_task(job_json, base_dir, shard, out, threads):
    init_process(threads, None)
    return render_shard(job_json, base_dir, shard, out)


def _run_ray(job_json, base_dir, todo, out, workers, threads, address, finished) -> None:
    try:
        import ray
    except ImportError:
        raise RunError("--engine ray needs Ray: pip install 'marsopnav[ray]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        kwargs = {"include_dashboard": False, "log_to_driver": False, "ignore_reinit_error": True}
        if address:
            ray.init(address=address, **kwargs)
        else:
            ray.init(num_cpus=workers * threads, **kwargs)
    try:
        task = ray.remote(num_cpus=threads, max_retries=0)(_ray_task)
        pending = [task.remote(job_json, base_dir, k, str(out), threads) for k in todo]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                finished(ray.get(done[0]))
            except ray.exceptions.RayTaskError as exc:
                for p in pending:
                    ray.cancel(p, force=True)
                cause = exc.cause if hasattr(exc, "cause") else exc
                if isinstance(cause, OSError):
                    raise RunFailed(
                        f"writing a shard in {out} failed: {cause.strerror or cause}; finished shards are "
                        "intact, fix the cause and run again with --resume"
                    ) from None
                raise RunFailed(f"a Ray task failed: {cause}") from None
    finally:
        if started_here:
            ray.shutdown()


class _Progress:
    """One rich progress bar over the whole dataset: images done of the total (``done`` of them before this run),
    images per second, ETA (thread-safe ``advance``)."""

    def __init__(self, total: int, done: int = 0, enabled: bool = True, on_note=print):
        self.enabled = enabled and total > done
        self.on_note = on_note
        self.lock = threading.Lock()
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.t0 = time.perf_counter()
            self.done = 0
            self.progress = Progress(
                TextColumn("[bold]rendering"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("images"),
                TextColumn("{task.fields[rate]}"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                transient=False,
            )
            self.task = self.progress.add_task("render", total=total, completed=done, rate="")
            self.progress.start()

    def advance(self, n: int) -> None:
        if not self.enabled:
            return
        with self.lock:
            self.done += n
            rate = self.done / max(time.perf_counter() - self.t0, 1e-9)
            self.progress.update(self.task, advance=n, rate=f"{rate:.2f} img/s")

    def note(self, text: str) -> None:
        """A line above the bar (or through ``on_note`` when the bar is off)."""
        if self.enabled:
            self.progress.console.print(f"  {text}", highlight=False)
        else:
            self.on_note(text)

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()
