"""The REST API under /api, the landing page, and the viewer (viser's client, its websocket proxied).

One origin serves everything: ``/`` (static landing page), ``/viewer`` (viser's single-file
client; its websocket at ``/viewer`` is forwarded to the viser server on a loopback port),
``/api/*`` and ``/docs``. With a token configured, every API call and the viewer's websocket must
present it (``Authorization: Bearer``, ``X-Token``, a ``token`` query parameter or the cookie that
the landing page and viewer set after one good query token).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import hmac
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import viser
from fastapi import APIRouter, Depends, FastAPI, HTTPException, Request, WebSocket
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api_models import (
    DemoRequest,
    ErrorReply,
    ExtendRequest,
    ForcesRequest,
    GraspRequest,
    ImproveRequest,
    LabelRequest,
    SampleRequest,
    SelectRequest,
    SpeedRequest,
    TrainRequest,
)
from app.checks import MAX_UPLOAD_BYTES, RequestError
from app.state import AppState
from sim.errors import SpiroflowError

STATIC = Path(__file__).resolve().parent.parent / "static"
VIEWER_HTML = Path(viser.__file__).parent / "client" / "build" / "index.html"
VIEWER_BOOT = (STATIC / "viewer_boot.html", STATIC / "viewer_keys.html")
"""Injected into viser's client page: a "connecting" cover until the app's panel has arrived, no
client-side "File uploaded successfully." before the app's own verdict on an upload; keyboard control."""
COOKIE = "spiroflow_token"
log = logging.getLogger("spiroflow.api")

def validation_detail(errors: Any) -> str:
    """One sentence from pydantic's errors, naming each field; never echoes the input (it may be NaN)."""
    parts = []
    for err in list(errors)[:5]:
        loc = ".".join(str(x) for x in err.get("loc", ()) if x != "body") or "body"
        parts.append(f"{loc}: {err.get('msg', 'invalid value')}")
    return "; ".join(parts) or "invalid request"


def _token_ok(request_token: str | None, token: str | None) -> bool:
    return token is None or (request_token is not None and hmac.compare_digest(request_token, token))


def _presented(headers: Any, query: Any, cookies: Any) -> str | None:
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        return auth[7:].strip()
    return headers.get("x-token") or query.get("token") or cookies.get(COOKIE)


def create_app(state: AppState, viser_port: int, token: str | None = None) -> FastAPI:
    """The FastAPI application around one AppState and its viser server on ``viser_port`` (loopback)."""
    # Swagger UI from the package's own copy (fastapi-offline), not a CDN: lab networks are often
    # offline. /redoc is dropped: one set of API docs is enough.
    app = FastAPIOffline(title="spiroflow", version="0.1.0", redoc_url=None, favicon_url="/favicon.ico",
                         description="SpiRob teleoperation, demonstrations and rectified-flow grasping policies.",
                         responses={"4XX": {"model": ErrorReply, "description": "bad input: `detail` says what and why"}})

    def auth(request: Request) -> None:
        if not _token_ok(_presented(request.headers, request.query_params, request.cookies), token):
            raise HTTPException(401, "missing or wrong token")

    _error_handlers(app)
    _pages(app, auth, token, viser_port)
    for routes in (_live_routes(state), _data_routes(state), _job_routes(state), _policy_routes(state)):
        app.include_router(routes, dependencies=[Depends(auth)])
    return app


def _error_handlers(app: FastAPI) -> None:
    """Every error answers JSON with a ``detail``: refusals with their status, the rest as 500 and a log line."""
    @app.exception_handler(SpiroflowError)
    async def _refused(_: Request, e: SpiroflowError) -> JSONResponse:
        # Every refusal of the project (bad input, unknown names, conflicts) carries its own status.
        return JSONResponse({"detail": e.detail}, status_code=e.status)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, e: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": validation_detail(e.errors())}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_: Request, e: StarletteHTTPException) -> JSONResponse:
        return JSONResponse({"detail": str(e.detail)}, status_code=e.status_code, headers=e.headers)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, e: Exception) -> JSONResponse:
        log.exception("unexpected error in %s %s", request.method, request.url.path)
        return JSONResponse({"detail": f"internal error ({type(e).__name__}); the server log has the details"},
                            status_code=500)


def _pages(app: FastAPI, auth: Callable[[Request], None], token: str | None, viser_port: int) -> None:
    """The landing page, the viewer (viser's client) and its websocket proxy, the favicon, static files."""

    def _remember(resp: Response, request: Request) -> Response:
        if token is not None and _token_ok(request.query_params.get("token"), token):
            resp.set_cookie(COOKIE, token, httponly=True, samesite="strict")
        return resp

    @app.get("/", include_in_schema=False)
    def index(request: Request, _: None = Depends(auth)) -> Response:
        return _remember(FileResponse(STATIC / "index.html"), request)

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon() -> FileResponse:
        return FileResponse(STATIC / "favicon.ico", media_type="image/x-icon")

    @app.get("/viewer", include_in_schema=False)
    @app.get("/viewer/", include_in_schema=False)
    def viewer(request: Request, _: None = Depends(auth)) -> Response:
        return _remember(HTMLResponse(viewer_html()), request)

    app.mount("/static", StaticFiles(directory=STATIC), name="static")

    @app.websocket("/viewer")
    async def viewer_socket(ws: WebSocket) -> None:
        if not _token_ok(_presented(ws.headers, ws.query_params, ws.cookies), token):
            await ws.close(code=4401)
            return
        await _proxy(ws, viser_port)


def _data_routes(state: AppState) -> APIRouter:
    """The dataset (download, upload) and its demos (list, record, delete)."""
    r = APIRouter()

    @r.get("/api/dataset.h5", response_class=Response,
             responses={200: {"content": {"application/x-hdf5": {"schema": {"type": "string", "format": "binary"}}},
                              "description": "the current dataset (HDF5)"}})
    def download() -> Response:
        return Response(state.data.dataset_bytes(), media_type="application/x-hdf5",
                        headers={"Content-Disposition": f'attachment; filename="{state.dataset_path.name}"'})

    @r.get("/api/dataset.lerobot.zip", response_class=Response,
             responses={200: {"content": {"application/zip": {"schema": {"type": "string", "format": "binary"}}},
                              "description": "the current dataset as a zipped LeRobotDataset v3.0 folder"}})
    def download_lerobot() -> Response:
        body = state.data.dataset_lerobot_zip()
        return Response(body, media_type="application/zip", headers={
            "Content-Disposition": f'attachment; filename="{state.dataset_path.stem}_lerobot.zip"'})

    @r.post("/api/dataset", openapi_extra={"requestBody": {
        "required": True, "description": "a spiroflow HDF5 dataset, as the raw request body",
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}}}})
    async def upload(request: Request) -> dict[str, Any]:
        """Replace the current dataset with an uploaded HDF5 file (raw body), after validating it."""
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > MAX_UPLOAD_BYTES:
            raise RequestError(f"upload is {length} bytes; the limit is {MAX_UPLOAD_BYTES}", 413)
        body = bytearray()
        async for chunk in request.stream():
            body += chunk
            if len(body) > MAX_UPLOAD_BYTES:
                raise RequestError(f"upload is over the {MAX_UPLOAD_BYTES}-byte limit", 413)
        count = await asyncio.to_thread(state.data.upload, bytes(body))
        return {"demos": count, "dataset": state.dataset_path.name}

    @r.get("/api/demos")
    def demos() -> dict[str, Any]:
        rows = state.data.demo_summaries()
        return {"num_demos": len(rows), "dataset": state.dataset_path.name, "demos": rows}

    @r.post("/api/demos", status_code=201)
    def add_demo(req: DemoRequest) -> dict[str, Any]:
        """Execute the forces from rest at the target, record them as a demonstration and save it."""
        name, count, result = state.data.record_demo(req.target, req.forces, req.rate_hz)
        return {"name": name, "num_demos": count, **result.to_dict()}

    @r.post("/api/demos/{name}/label")
    def label(name: str, req: LabelRequest) -> dict[str, Any]:
        """Label one demo: its quality (bad ones can be left out of training), tags and a note."""
        d = state.data.label_demo(name, req.quality, req.tags, req.note)
        return {"name": d.name, "quality": d.quality, "tags": list(d.tags), "note": d.note}

    @r.delete("/api/demos/{name}")
    def delete(name: str) -> dict[str, Any]:
        return {"deleted": name, "num_demos": state.data.delete_demo(name)}

    return r


def _live_routes(state: AppState) -> APIRouter:
    """The live arm: health (with its speed), teleop forces and slow motion."""
    r = APIRouter()

    @r.get("/api/health")
    def health() -> dict[str, Any]:
        cur = state.policies.current
        return {"status": "ok", "demos": state.data.num_demos(), "policy": state.policies.policy is not None,
                "policy_in_use": None if cur is None else {"id": cur.id, "label": cur.label, "source": cur.source},
                "sim_time_s": state.sim.frame().time_s, "realtime_factor": state.sim.rtf, "speed": state.sim.speed,
                "training": state.jobs.running() is not None}

    @r.post("/api/forces")
    def forces(req: ForcesRequest) -> dict[str, Any]:
        """Teleoperate the live arm: set both tendon tensions, as the two sliders do."""
        f = state.set_forces(req.forces)
        return {"forces": f.tolist(), "sim_time_s": state.sim.frame().time_s}

    @r.post("/api/speed")
    def speed(req: SpeedRequest) -> dict[str, Any]:
        """Run the live arm in slow motion (0.1..1 × real time); recordings keep simulated time."""
        return {"speed": state.sim.set_speed(req.speed)}

    return r


def _job_routes(state: AppState) -> APIRouter:
    """Background jobs: training and growing the data, their status and cancel (``/api/train`` kept as an alias)."""
    r = APIRouter()

    @r.post("/api/train", status_code=202)
    def train(req: TrainRequest) -> dict[str, Any]:
        return state.start_training(req.preset, req.model, req.iters, req.seed, req.lr, req.exclude_bad, req.device,
                                    req.check).to_dict()

    @r.post("/api/improve", status_code=202)
    def improve(req: ImproveRequest) -> dict[str, Any]:
        """Background job: the policy in use learns from its own verified grasps (poll /api/jobs/{id})."""
        return state.start_improve(req.targets, req.verify, req.rounds, req.iters, req.seed, req.check,
                                   req.adopt).to_dict()

    @r.post("/api/demos/extend", status_code=202)
    def extend_demos(req: ExtendRequest) -> dict[str, Any]:
        """Background job: the expert adds ``n`` demos where the policy in use fails (poll /api/jobs/{id})."""
        return state.start_extend(req.n, req.seed, req.candidates).to_dict()

    @r.get("/api/jobs")
    @r.get("/api/train")
    def all_jobs() -> dict[str, Any]:
        return {"jobs": [j.to_dict() for j in state.jobs.list()]}

    def known_job(job_id: str) -> Any:
        j = state.jobs.get(job_id)
        if j is None:
            raise RequestError(f"no job {job_id[:40]!r}", 404)
        return j

    @r.get("/api/jobs/{job_id}")
    @r.get("/api/train/{job_id}")
    def one_job(job_id: str) -> dict[str, Any]:
        return known_job(job_id).to_dict()

    @r.post("/api/jobs/{job_id}/cancel")
    @r.post("/api/train/{job_id}/cancel")
    def cancel_job(job_id: str) -> dict[str, Any]:
        return state.jobs.cancel(known_job(job_id).id).to_dict()
    return r


def _policy_routes(state: AppState) -> APIRouter:
    """The policies (list, select, the one in use), sampling and verified grasps."""
    r = APIRouter()

    @r.get("/api/policy")
    def policy() -> dict[str, Any]:
        return {"trained": state.policies.policy is not None, **state.policies.policy_info}

    @r.post("/api/sample")
    def sample(req: SampleRequest) -> dict[str, Any]:
        o, s = state.policies.sample(req.target, req.n, req.steps, req.seed, req.noise_scale)
        return {"target": list(o), "n": req.n, "steps": req.steps, "seed": req.seed, "noise_scale": req.noise_scale,
                "forces": s.forces.tolist(), "durations": s.durations.tolist()}

    @r.get("/api/policies")
    def policies() -> dict[str, Any]:
        return state.policies.policy_list()

    @r.post("/api/policies/select")
    def select_policy(req: SelectRequest) -> dict[str, Any]:
        return state.policies.select_policy(req.id)

    @r.post("/api/grasp")
    def grasp(req: GraspRequest) -> dict[str, Any]:
        o, v = state.policies.verified(req.target, req.n, req.verify, req.steps, req.seed, req.noise_scale, req.cage)
        results = v.results
        return {"target": list(o), "n": req.n, "verify": req.verify, "successes": sum(r.enclosed for r in results),
                "candidates_grasped": v.grasped.tolist(), "chosen": v.chosen.tolist(),
                "results": [r.to_dict() for r in results], "durations": v.samples.durations.tolist(),
                **results[0].to_dict()}
    return r


@functools.cache
def viewer_html() -> str:
    """viser's single-file client with the app's boot snippet at the end of its <head>."""
    boot = "".join(p.read_text(encoding="utf-8") for p in VIEWER_BOOT)
    return VIEWER_HTML.read_text(encoding="utf-8").replace("</head>", boot + "</head>", 1)


async def _proxy(ws: WebSocket, port: int) -> None:
    """Forward one browser websocket to viser, bytes both ways, keeping its 'viser-v…' subprotocol."""
    import websockets

    protocols = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    await ws.accept(subprotocol=protocols[0] if protocols else None)
    try:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=protocols or None,  # type: ignore[arg-type]
                                      max_size=None, compression=None, open_timeout=10) as upstream:

            async def up() -> None:
                with contextlib.suppress(Exception):  # either side closing ends the pump
                    while True:
                        msg = await ws.receive()
                        if msg["type"] == "websocket.disconnect":
                            await upstream.close()
                            return
                        data = msg.get("bytes")
                        await upstream.send(data if data is not None else msg.get("text", ""))

            async def down() -> None:
                with contextlib.suppress(Exception):
                    async for data in upstream:
                        if isinstance(data, bytes):
                            await ws.send_bytes(data)
                        else:
                            await ws.send_text(data)

            tasks = [asyncio.create_task(up()), asyncio.create_task(down())]
            _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in pending:
                t.cancel()
    except Exception as e:  # viser unreachable or the handshake failed: the browser sees a closed socket
        log.warning("viewer websocket to viser on port %d failed: %s: %s", port, type(e).__name__, e)
    finally:
        with contextlib.suppress(Exception):
            await ws.close()
