"""A typed Python client of ``pbdlab serve`` (httpx, keep-alive), for the CLI and the tests.

It imports nothing of the server (no FastAPI), so a robot-side program stays light::

    with Client("http://127.0.0.1:8000", token=None) as api:
        plan = api.plan("cylinder1", [Pose(0, -0.12, 0.05, 1, 0, 0, 0)])[0]

An answer other than 2xx raises :class:`ApiError` with the status and the service's own
one-line detail (for a 422, every field path and message).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import httpx
import numpy as np

from learning.errors import PbdlabError

__all__ = ["ApiError", "Client", "Pose", "RemoteStepper", "read_token"]


class ApiError(PbdlabError):
    """The service answered with an error (or could not be reached)."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


class Pose(NamedTuple):
    """A hand pose in the object frame: position m, quaternion (w, x, y, z)."""

    x: float
    y: float
    z: float
    qw: float
    qx: float
    qy: float
    qz: float

    def to_json(self) -> dict[str, float]:
        return {k: float(v) for k, v in self._asdict().items()}


def read_token(path: Path) -> str:
    """The bearer token in ``path`` (its first line), or one line saying why not."""
    try:
        token = Path(path).read_text().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise ApiError(f"{path}: cannot read the token ({exc})") from None
    if not token:
        raise ApiError(f"{path}: the token file is empty")
    return token


def _detail(response: httpx.Response) -> str:
    try:
        detail = response.json().get("detail")
    except ValueError:
        return response.text[:200]
    if isinstance(detail, list):  # FastAPI's 422: one entry per field
        return "; ".join(f"{'.'.join(str(p) for p in d.get('loc', []))}: {d.get('msg')}"
                         for d in detail)
    return str(detail)


class Client:
    """One keep-alive connection pool to the service at ``url``. ``http`` may be an
    ``httpx.Client`` of one's own (e.g. FastAPI's ``TestClient``)."""

    def __init__(self, url: str = "http://127.0.0.1:8000", *, token: str | None = None,
                 timeout_s: float = 60.0, http: httpx.Client | None = None) -> None:
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self.url = url.rstrip("/")
        self.http = http or httpx.Client(base_url=self.url, timeout=timeout_s)
        self.http.headers.update(headers)

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.http.close()

    def request(self, method: str, path: str, **kw: Any) -> httpx.Response:
        """``method path``; a 2xx answer, else :class:`ApiError` naming what was wrong."""
        try:
            response = self.http.request(method, path, **kw)
        except httpx.HTTPError as exc:
            raise ApiError(f"{self.url}{path}: {exc or type(exc).__name__}") from None
        if response.status_code >= 400:
            raise ApiError(f"{method} {path}: {response.status_code} {_detail(response)}",
                           response.status_code)
        return response

    def call(self, method: str, path: str, **kw: Any) -> Any:
        return self.request(method, path, **kw).json()

    # ------------------------------------------------------------------ health, registry

    def healthy(self) -> bool:
        try:
            return self.http.get("/healthz").status_code == 200
        except httpx.HTTPError:
            return False

    def models(self) -> list[dict[str, Any]]:
        return list(self.call("GET", "/v1/models")["models"])

    def model(self, name: str) -> dict[str, Any]:
        return dict(self.call("GET", f"/v1/models/{name}"))

    def reload(self) -> list[dict[str, Any]]:
        return list(self.call("POST", "/v1/models/reload")["models"])

    # ------------------------------------------------------------------ grasp (ch. 3)

    def plan(self, model: str, poses: Sequence[Pose]) -> list[dict[str, Any]]:
        """Plans for ``poses`` (one request; at most 10,000)."""
        body = {"poses": [Pose(*p).to_json() for p in poses]}
        return list(self.call("POST", f"/v1/models/{model}/plan", json=body)["plans"])

    def plan_compound(self, obj: dict[str, Any], models: dict[str, str],
                      poses: Sequence[Pose]) -> list[dict[str, Any]]:
        body = {"object": obj, "models": models, "poses": [Pose(*p).to_json() for p in poses]}
        return list(self.call("POST", "/v1/grasp/compound/plan", json=body)["plans"])

    # ------------------------------------------------------------------ bottle (ch. 4)

    def open_session(self, model: str, **settings: Any) -> dict[str, Any]:
        return dict(self.call("POST", f"/v1/models/{model}/sessions", json=settings))

    def step(self, model: str, session: str, displacement: float, torque: float, grip: float,
             *, reset: bool = False) -> dict[str, Any]:
        body = {"state": {"displacement": displacement, "torque": torque, "grip": grip},
                "reset": reset}
        return dict(self.call("POST", f"/v1/models/{model}/sessions/{session}/step",
                              json=body))

    def close_session(self, model: str, session: str) -> dict[str, Any]:
        return dict(self.call("DELETE", f"/v1/models/{model}/sessions/{session}"))

    def stepper(self, model: str, *, single: bool = False) -> RemoteStepper:
        return RemoteStepper(self, model, single=single)

    # ------------------------------------------------------------------ boxes (ch. 5)

    def generate(self, model: str, mix: dict[str, float], *, extrapolate: bool = False,
                 seed: int = 0) -> dict[str, Any]:
        """The motion for ``mix`` ({primitive: c}): ``motion`` rows of the 8 arm angles,
        rad, ``t_s`` s, ``rate_hz``, the full ``coefficients``."""
        return dict(self.call("POST", f"/v1/models/{model}/generate",
                              json=self._generate_body(mix, extrapolate, seed)))

    def generate_csv(self, model: str, mix: dict[str, float], *, extrapolate: bool = False,
                     seed: int = 0) -> str:
        """:meth:`generate` as CSV: ``t_s`` then the 8 arm angles, rad."""
        return self.request("POST", f"/v1/models/{model}/generate",
                            json=self._generate_body(mix, extrapolate, seed),
                            headers={"Accept": "text/csv"}).text

    @staticmethod
    def _generate_body(mix: dict[str, float], extrapolate: bool, seed: int) -> dict[str, Any]:
        return {"mix": {str(k): float(v) for k, v in mix.items()},
                "extrapolate": bool(extrapolate), "seed": int(seed)}

    def recognize(self, model: str, angles: Any, rate_hz: float) -> dict[str, Any]:
        """Name a motion given as rows (n, 8) of arm angles, rad, sampled at ``rate_hz``."""
        rows = np.asarray(angles, dtype=float).tolist()
        return dict(self.call("POST", f"/v1/models/{model}/recognize",
                              json={"angles": rows, "rate_hz": float(rate_hz)}))

    def recognize_recording(self, model: str, path: Path) -> dict[str, Any]:
        """Name the motion in a raw MCAP recording (uploaded whole; at most 32 MiB)."""
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise ApiError(f"{path}: cannot read ({exc.strerror})") from None
        return dict(self.call("POST", f"/v1/models/{model}/recognize", content=data,
                              headers={"Content-Type": "application/octet-stream"}))

    def command(self, model: str, mix: dict[str, float], sentence: str,
                seed: int = 0) -> dict[str, Any]:
        """Correct ``mix`` by ``sentence`` (e.g. "go higher"); the new mixture's motion."""
        body = {"mix": {str(k): float(v) for k, v in mix.items()}, "sentence": sentence,
                "seed": int(seed)}
        return dict(self.call("POST", f"/v1/models/{model}/command", json=body))

    def coefficient(self, model: str, target: float, *, effects_csv: str | None = None,
                    kind: str | None = None, extrapolate: bool = False) -> dict[str, Any]:
        """The mixture whose effect is ``target``, cm, from an effects table given inline
        (``effects_csv``) or kept in the model folder (``kind``: size or height)."""
        body: dict[str, Any] = {"target": float(target), "extrapolate": extrapolate}
        if effects_csv is not None:
            body["effects_csv"] = effects_csv
        if kind is not None:
            body["kind"] = kind
        return dict(self.call("POST", f"/v1/models/{model}/coefficient", json=body))

    # ------------------------------------------------------------------ training jobs

    def submit_job(self, kind: str, dataset: str, **params: Any) -> dict[str, Any]:
        """Train a ``kind`` model (bottle, grasp, boxes) on the dataset folder ``dataset``
        under the service's data folder; ``params`` as the kind takes them (``name`` names
        the model). The job as queued or started."""
        body = {"kind": kind, "dataset": dataset, "params": params}
        return dict(self.call("POST", "/v1/jobs", json=body))

    def job(self, job_id: str) -> dict[str, Any]:
        return dict(self.call("GET", f"/v1/jobs/{job_id}"))

    def jobs(self) -> list[dict[str, Any]]:
        return list(self.call("GET", "/v1/jobs")["jobs"])

    def cancel_job(self, job_id: str) -> dict[str, Any]:
        """Cancel the job; its state once its process has ended (``cancelled``)."""
        return dict(self.call("DELETE", f"/v1/jobs/{job_id}"))

    def wait_job(self, job_id: str, timeout_s: float = 600.0,
                 poll_s: float = 0.2) -> dict[str, Any]:
        """Poll the job until it has ended (done, failed or cancelled) and return it;
        :class:`ApiError` if it is still queued or running after ``timeout_s``."""
        import time

        deadline = time.monotonic() + timeout_s
        while True:
            info = self.job(job_id)
            if info["state"] in ("done", "failed", "cancelled"):
                return info
            if time.monotonic() >= deadline:
                raise ApiError(f"job {job_id}: still {info['state']} after {timeout_s:g} s "
                               f"(stage {info.get('stage')!r})")
            time.sleep(poll_s)


class RemoteStepper:
    """A bottle control session as a :class:`services.controller.bottle.Stepper`: the
    robot's loop runs here, each turning tick is one ``step`` request. ``config`` is the
    session's :class:`~services.controller.bottle.RunConfig` (turn, rate, limits)."""

    def __init__(self, client: Client, model: str, *, single: bool = False) -> None:
        from services.controller.bottle import RunConfig

        self.client, self.model = client, model
        info = client.open_session(model, single=single)
        self.id: str = info["id"]
        self.info = info
        self.names = tuple(info["modules"])
        fields = {f.name for f in dataclasses.fields(RunConfig)}
        self.config = RunConfig(**{k: v for k, v in info.items() if k in fields
                                   and k != "rate_by_s_rad_s"},
                                rate_by_s_rad_s=np.asarray(info["rate_by_s_rad_s"]))
        self._reset = True

    def begin(self) -> None:
        self._reset = True

    def step(self, displacement_rad: float, torque_nm: float, grip_n: float) -> Any:
        from services.controller.bottle import Tick

        out = self.client.step(self.model, self.id, float(displacement_rad), float(torque_nm),
                               float(grip_n), reset=self._reset)
        self._reset = False
        lam = np.array([out["responsibilities"][n] for n in self.names])
        return Tick((out["command"]["torque"], out["command"]["grip"]), lam, out["outside"])

    def close(self) -> None:
        try:
            self.client.close_session(self.model, self.id)
        except ApiError:
            pass  # expired already: nothing to close

    def __enter__(self) -> RemoteStepper:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
