"""The browser app's HTTP API and page (``shadowqr serve``): a face of the library, which does
all the work (``surface.model.prepare``, ``placement.find_spots``, ``pipeline.embed``,
``verify``); see docs/web.md for the API.

Built by ``create_app(Settings(...))`` so every test gets its own app, store and job pool.
"""
from __future__ import annotations

import asyncio
import json
import math
import shutil
import tempfile
import weakref
from contextlib import asynccontextmanager
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Literal

from fastapi import APIRouter, FastAPI, File, Query, Request, UploadFile
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response, StreamingResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, Field

from ..code import qr
from ..config import AUTO_MIN_MODULE_MM, Options, is_auto, parse_module_size, parse_point
from ..data import DEMO_TEXT
from ..errors import OptionError, PlacementError, ShadowQRError, UserError
from ..fabrication.materials import MATERIALS
from ..fabrication.printers import AXES, PRINTERS
from ..guide.scan import axis_words
from . import worker
from .jobs import JobPool, QueueFullError, error_field
from .store import MeshStore, NotFoundError, TooLargeError

STATIC = Path(__file__).parent / "static"
#: Content types of the files a job writes.
MEDIA_TYPES = {".stl": "model/stl", ".3mf": "model/3mf", ".json": "application/json",
               ".png": "image/png"}
#: How often the events stream looks at its job, and sends a keep-alive comment (s).
EVENT_POLL_S = 0.2
KEEPALIVE_S = 15.0
#: Body limit of every request but an upload (JSON: a payload, a point, options).
JSON_BODY_BYTES = 1 << 20
#: The library's defaults: every default of the API and the page comes from here.
DEFAULTS = Options()
#: The stages an embed runs, for the progress bar's total (the search only with 'auto').
EMBED_STAGES = ("qr", "load", "place", "sample", "initial_carve", "shade", "modules",
                "modules_eval", "carve", "carve_eval", "post", "check", "window", "build",
                "write")


@dataclass(frozen=True)
class Settings:
    """What ``shadowqr serve`` configures."""

    max_upload_mb: float = 200.0
    """Largest mesh file accepted (HTTP 413 above)."""
    max_faces: int = 2_000_000
    """Most triangles a mesh may have (HTTP 413 above)."""
    job_timeout_s: float = 900.0
    """A job running longer is stopped and fails."""
    max_queue: int = 16
    """Jobs that may wait for a worker; one more is refused (HTTP 429 with Retry-After)."""
    workers: int | None = None
    """Jobs running at once; at most (and by default) the core count."""
    job_ttl_s: float = 3600.0
    """Finished jobs and their files are deleted this long after they end."""
    mesh_ttl_s: float = 3600.0
    """Uploaded meshes are deleted this long after their last use."""
    max_meshes: int = 64
    """Uploads kept at once; beyond it the least recently used goes (its id then answers 404),
    so this bounds the server's disk and memory by users, not by time alone."""
    root: Path | None = None
    """Folder for uploads and job folders (default: a new temporary folder, removed at exit)."""


class MeshInfo(BaseModel):
    id: str
    name: str
    faces: int
    bounds_mm: list[list[float]]
    watertight: bool
    scale: float


class SpotList(BaseModel):
    spots: list[dict]
    module_size_mm: float
    seconds: float


class CheckedSpot(BaseModel):
    spot: dict


class JobRequest(BaseModel):
    mesh_id: str
    text: str
    at: list[float] | str = Field(description="[x, y, z] in mm on the surface, or 'auto'")
    options: dict = Field(default_factory=dict, description="shadowqr.Options fields")


class JobId(BaseModel):
    id: str


class JobState(BaseModel):
    id: str
    kind: Literal["embed", "verify"]
    state: Literal["queued", "running", "done", "failed"]
    stage: str
    progress: float
    error: str | None
    field: str | None
    report: dict | None
    files: list[str]


def create_app(settings: Settings = Settings()) -> FastAPI:
    """The app: the API under /api and the page at /."""
    own_root = settings.root is None
    root = Path(tempfile.mkdtemp(prefix="shadowqr-web-")) if own_root else Path(settings.root)
    store = MeshStore(root, int(settings.max_upload_mb * 2**20), ttl_s=settings.mesh_ttl_s,
                      max_faces=settings.max_faces, max_meshes=settings.max_meshes)
    pool = JobPool(root, settings.workers, ttl_s=settings.job_ttl_s,
                   max_queue=settings.max_queue, timeout_s=settings.job_timeout_s)

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        sweeper = asyncio.create_task(_sweep(store, pool))
        yield
        sweeper.cancel()
        pool.shutdown()
        cleanup()

    app = FastAPI(title="shadowqr", lifespan=lifespan,
                  description="Embed QR codes that show under a lamp into 3D-printable meshes.")
    # Our own temporary folder goes at shutdown, or at exit if the app never ran.
    cleanup = weakref.finalize(app, shutil.rmtree, str(root), True) if own_root else \
        (lambda: None)
    app.state.store, app.state.pool, app.state.settings = store, pool, settings
    app.add_middleware(BodyLimit, upload_bytes=store.max_bytes + (1 << 20))
    _error_handlers(app)
    app.include_router(defaults_router(settings, pool))
    app.include_router(meshes_router(store))
    app.include_router(jobs_router(store, pool))
    app.mount("/", StaticFiles(directory=STATIC, html=True), name="page")
    return app


async def _sweep(store: MeshStore, pool: JobPool, every_s: float = 60.0) -> None:
    while True:
        await asyncio.sleep(every_s)
        store.expire()
        pool.expire()


def _error(exc: Exception, status: int) -> JSONResponse:
    return JSONResponse({"error": str(exc), "field": error_field(exc)}, status_code=status)


def _error_handlers(app: FastAPI) -> None:
    @app.exception_handler(QueueFullError)
    async def queue_full(request: Request, exc: QueueFullError):
        response = _error(exc, 429)
        response.headers["Retry-After"] = str(exc.retry_after_s)
        return response

    @app.exception_handler(UserError)
    async def user_error(request: Request, exc: UserError):
        status = 413 if isinstance(exc, TooLargeError) else \
            404 if isinstance(exc, NotFoundError) else 400
        return _error(exc, status)

    @app.exception_handler(ShadowQRError)
    async def internal_error(request: Request, exc: ShadowQRError):
        return _error(exc, 500)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError):
        problem = exc.errors()[0]
        where = ".".join(str(p) for p in problem.get("loc", ()) if p not in ("body", "query"))
        return JSONResponse({"error": f"{where or 'request'}: {problem.get('msg', 'invalid')}",
                             "field": where.split(".")[0] or None}, status_code=422)


class BodyLimit:
    """Refuses bodies over the limit before they are read: an upload may be
    ``upload_bytes`` long (it must say so in Content-Length, as browsers do), anything else
    ``JSON_BODY_BYTES``."""

    def __init__(self, app, upload_bytes: int):
        self.app = app
        self.upload_bytes = upload_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] not in ("POST", "PUT", "PATCH"):
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        upload = scope["path"] == "/api/meshes"
        limit = self.upload_bytes if upload else JSON_BODY_BYTES
        length = headers.get(b"content-length")
        if length is None and upload:
            response = JSONResponse({"error": "the upload has no Content-Length; send the file "
                                     "as multipart form data in the field 'file'",
                                     "field": "file"}, status_code=411)
        elif length is not None and (not length.isdigit() or int(length) > limit):
            response = JSONResponse({"error": f"the request is over this server's "
                                     f"{limit / 2**20:g} MB limit; simplify the mesh or restart "
                                     "shadowqr serve with a larger --max-upload-mb",
                                     "field": "file" if upload else None}, status_code=413)
        else:
            return await self.app(scope, receive, send)
        await response(scope, receive, send)


def defaults_router(settings: Settings, pool: JobPool) -> APIRouter:
    router = APIRouter(prefix="/api", tags=["page"])

    @router.get("/defaults")
    def defaults():
        """The settings the page starts with (``Options()``, None meaning 'auto') and this
        server's limits, so that the page and the command line start alike."""
        return {"text": DEMO_TEXT, "options": default_options(), **print_choices(),
                "limits": {"max_upload_mb": settings.max_upload_mb,
                           "max_faces": settings.max_faces,
                           "job_timeout_s": settings.job_timeout_s,
                           "max_queue": settings.max_queue, "workers": pool.workers}}

    return router


def print_choices() -> dict:
    """The print settings' choices, from the library's tables: ``materials`` (name, words,
    albedo, glossy), ``printers`` (name, words, layer and line in mm) and ``print_up`` (the
    model axes 'up on the bed' may name, after 'auto')."""
    return {"materials": [{"name": m.name, "words": m.words, "albedo": m.albedo,
                           "glossy": m.glossy} for m in MATERIALS.values()],
            "printers": [{"name": p.name, "words": p.words, "layer_mm": p.layer_mm,
                          "line_mm": p.line_mm} for p in PRINTERS.values()],
            "print_up": ["auto"] + [axis.upper() for axis in AXES]}


def default_options() -> dict:
    """``Options()``'s fields as JSON (the shading model's settings left out)."""
    return {f.name: getattr(DEFAULTS, f.name) for f in fields(Options) if f.name != "shade"}


def face_words(normal) -> str:
    """Which face of the model a spot is on, from its normal in model axes: 'top face
    (+Z)', 'bottom face (−Z)', 'side facing −X' (the scan guide's ``axis_words``)."""
    axes = axis_words(normal)
    main = axes.split("/")[0]
    if main == "+Z":
        return f"top face ({axes})"
    if main == "−Z":
        return f"bottom face ({axes})"
    return f"side facing {axes}"


def _named(spot: dict) -> dict:
    return {**spot, "face": face_words(spot["normal"])} if spot.get("normal") else spot


def meshes_router(store: MeshStore) -> APIRouter:
    router = APIRouter(prefix="/api/meshes", tags=["meshes"])

    @router.post("", response_model=MeshInfo)
    def upload(file: UploadFile = File(...), scale: float = 1.0):
        data = file.file.read(store.max_bytes + 1)
        stored = store.add(data, file.filename or "")
        store.model(stored, scale)
        return stored.describe(scale)

    @router.post("/bundled", response_model=MeshInfo)
    def bundled():
        return store.add_bundled().describe()

    @router.get("/{mesh_id}", response_model=MeshInfo)
    def describe(mesh_id: str, scale: float = 1.0):
        stored = store.get(mesh_id)
        store.model(stored, scale)
        return stored.describe(scale)

    @router.get("/{mesh_id}/mesh.stl")
    def display_mesh(mesh_id: str, scale: float = 1.0):
        data = store.display_stl(store.get(mesh_id), scale)
        return Response(data, media_type=MEDIA_TYPES[".stl"])

    @router.get("/{mesh_id}/spots", response_model=SpotList)
    def spots(mesh_id: str, text: str, module_size: str = str(DEFAULTS.module_size_mm),
              ecc: str = DEFAULTS.ecc,
              version: int | None = None, count: int = Query(5, ge=1, le=20),
              scale: float = 1.0):
        stored = store.get(mesh_id)
        options = _code_options(text, module_size, ecc, version, scale)
        found, seconds = store.spots(stored, text, options, count,
                                     module_size_auto=options.module_size_auto)
        size = AUTO_MIN_MODULE_MM if options.module_size_auto else options.module_size_mm
        return {"spots": [_named(s) for s in found], "seconds": round(seconds, 3),
                "module_size_mm": size}

    @router.get("/{mesh_id}/check", response_model=CheckedSpot)
    def check(mesh_id: str, at: str, text: str,
              module_size: str = str(DEFAULTS.module_size_mm), ecc: str = DEFAULTS.ecc,
              version: int | None = None, scale: float = 1.0):
        from ..placement import check_spots

        stored = store.get(mesh_id)
        point = parse_point(at)
        options = _code_options(text, module_size, ecc, version, scale)
        if options.module_size_auto:
            options = replace(options, module_size_mm=AUTO_MIN_MODULE_MM)
        spot = check_spots(store.model(stored, scale), text, [point], options)[0]
        if spot is None:
            raise PlacementError(
                f"the code cannot go at --at {at}: the surface there is too curved, folded, "
                "too near an edge or too thin for a "
                f"{_modules(text, options) * options.module_size_mm:.0f} mm code; click a "
                "flatter spot, use smaller modules, or Find spots")
        return {"spot": _named(spot)}

    return router


def _code_options(text: str, module_size: str, ecc: str, version, scale: float) -> Options:
    """Options for a spot search, validated, the payload checked against them."""
    options = Options(module_size_mm=parse_module_size(module_size), ecc=str(ecc).upper(),
                      version=version, scale=scale)
    _check_text(text, options)
    return options


def _check_text(text: str, options: Options) -> None:
    if not isinstance(text, str) or not text:
        raise OptionError("--text must be a non-empty string: type what the code holds")
    qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)


def _modules(text: str, options: Options) -> int:
    """Modules along the code's side, quiet zone included (what ``region_size_mm`` spans)."""
    grid = qr.encode(text, version=options.version, ecc=options.ecc, mask=options.mask)
    return grid.size + 2 * grid.quiet_zone


def jobs_router(store: MeshStore, pool: JobPool) -> APIRouter:
    router = APIRouter(prefix="/api/jobs", tags=["jobs"])

    @router.post("", response_model=JobId)
    def create(request: JobRequest):
        stored = store.get(request.mesh_id)
        options = _job_options(request.options)
        at = _job_at(request.at)
        _check_text(request.text, options)
        store.model(stored, options.scale)        # a mesh that cannot be read fails here
        search = ("search",) if at == "auto" or options.module_size_auto else ()
        job = pool.submit("embed", worker.embed_task,
                          (str(stored.path), request.text, at, options, stored.name),
                          EMBED_STAGES[:2] + search + EMBED_STAGES[2:],
                          source={"mesh_id": stored.id, "scale": options.scale})
        return {"id": job.id}

    @router.get("/{job_id}", response_model=JobState)
    def state(job_id: str):
        return pool.get(job_id).snapshot()

    @router.get("/{job_id}/events")
    async def events(job_id: str, request: Request):
        job = pool.get(job_id)
        return StreamingResponse(_event_stream(job, request), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache"})

    @router.get("/{job_id}/files/{name}")
    def download(job_id: str, name: str):
        path = pool.file(pool.get(job_id), name)
        return FileResponse(path, media_type=MEDIA_TYPES.get(path.suffix,
                                                             "application/octet-stream"))

    @router.delete("/{job_id}", response_model=JobState)
    def cancel(job_id: str):
        return pool.cancel(job_id).snapshot()

    @router.post("/{job_id}/verify", response_model=JobId)
    def verify(job_id: str, seed: int = 0):
        embedded = pool.get(job_id)
        if embedded.kind != "embed" or embedded.state != "done":
            raise OptionError(f"job {job_id} is not a finished embed ({embedded.kind}, "
                              f"{embedded.state}); verify a part once its embed is done")
        from ..verify.render import require_mitsuba

        require_mitsuba()
        stored = store.get(embedded.source["mesh_id"])
        job = pool.submit("verify", worker.verify_task,
                          (str(embedded.folder), str(stored.path), embedded.source["scale"],
                           seed))
        return {"id": job.id}

    return router


def _job_options(given: dict) -> Options:
    """``Options`` from the request's JSON (field names as in ``Options``)."""
    known = {f.name for f in fields(Options)} - {"shade"}
    unknown = sorted(set(given) - known)
    if unknown:
        raise OptionError(f"unknown option {unknown[0]!r}; the options are: "
                          f"{', '.join(sorted(known))}")
    return Options(**given)


def _job_at(at):
    if isinstance(at, str):
        if is_auto(at):
            return "auto"
        raise OptionError(f"--at must be three numbers [x, y, z] in mm or 'auto', got {at!r}")
    if len(at) != 3 or not all(math.isfinite(c) for c in at):
        raise OptionError(f"--at must be three finite numbers [x, y, z] in mm, got {at}")
    return tuple(float(c) for c in at)


async def _event_stream(job, request: Request):
    """Server-sent events: the job's state each time it changes, until it ends."""
    last, quiet = -1, 0.0
    while True:
        snapshot = job.snapshot()
        if snapshot["version"] != last:
            last, quiet = snapshot.pop("version"), 0.0
            yield f"data: {json.dumps(snapshot)}\n\n"
            if snapshot["state"] in ("done", "failed"):
                return
        elif quiet >= KEEPALIVE_S:
            quiet = 0.0
            yield ": keep-alive\n\n"
        if await request.is_disconnected():
            return
        await asyncio.sleep(EVENT_POLL_S)
        quiet += EVENT_POLL_S
