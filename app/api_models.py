"""The REST API's request and reply bodies (pydantic models): every field's type, range and meaning.

FastAPI validates each request against them before a handler runs (a bad one is a 422 whose
``detail`` names the field), and /docs shows them. The bounds come from ``sim/limits.py`` and
``app/checks.py``, the same the CLI and the page check.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field

from app.checks import MAX_DEMO_SAMPLES, MAX_EXTEND
from data.demo import RECORD_RATE_HZ
from sim.limits import APP_ITERS, DEVICES, LIVE_SPEED_RANGE, MAX_ITERS, MAX_NOISE_SCALE, MAX_VERIFY

Finite = Annotated[float, Field(allow_inf_nan=False)]
"""A JSON number that is not NaN or ±inf (Python's JSON parser accepts both)."""


class ErrorReply(BaseModel):
    """Every error reply: one sentence that names the field when a field was wrong."""

    detail: str


class SampleRequest(BaseModel):
    target: list[Finite] = Field(..., min_length=2, max_length=2, description="(x, z) in m, inside R_val")
    n: int = Field(100, ge=1, le=1000, description="sequences to draw")
    steps: int = Field(30, ge=1, le=1000, description="Euler steps")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    noise_scale: float = Field(1.0, ge=0.0, le=MAX_NOISE_SCALE, allow_inf_nan=False,
                               description="std of the flow's starting noise (0 = one deterministic sequence)")


class GraspRequest(SampleRequest):
    n: int = Field(1, ge=1, le=1000, description="sequences to draw and execute")
    verify: int = Field(1, ge=1, le=MAX_VERIFY, description="each executed sequence is the best of this many samples "
                                                            "checked in simulation (1 = the paper's single open-loop sample)")
    cage: bool = Field(False, description="also run the caging pull test on the enclosed ones (slower)")


class ForcesRequest(BaseModel):
    forces: list[Finite] = Field(..., min_length=2, max_length=2, description="(left, right) tensions in N, 0..F_max")


class SpeedRequest(BaseModel):
    speed: float = Field(..., ge=LIVE_SPEED_RANGE[0], le=LIVE_SPEED_RANGE[1], allow_inf_nan=False,
                         description="live arm speed, × real time (slow motion for teleoperation)")


class DemoRequest(BaseModel):
    target: list[Finite] = Field(..., min_length=2, max_length=2, description="(x, z) in m, inside R_val")
    forces: list[Annotated[list[Finite], Field(min_length=2, max_length=2)]] = Field(
        ..., min_length=4, max_length=MAX_DEMO_SAMPLES, description="(left, right) tendon tensions in N, one row per sample")
    rate_hz: float = Field(RECORD_RATE_HZ, ge=1.0, le=1000.0, allow_inf_nan=False, description="sample rate of `forces`")


class LabelRequest(BaseModel):
    quality: Literal["unlabelled", "good", "bad"] | None = Field(None, description="None: unchanged")
    tags: list[Annotated[str, Field(min_length=1, max_length=40)]] | None = Field(None, max_length=20,
                                                                                  description="replace the tags")
    note: str | None = Field(None, max_length=2000)


class ExtendRequest(BaseModel):
    n: int = Field(10, ge=1, le=MAX_EXTEND, description="expert demos to add where the policy in use fails")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    candidates: int | None = Field(None, ge=10, le=10_000,
                                   description="uniform targets the policy is tried at first (default max(200, 10·n))")


class SelectRequest(BaseModel):
    id: str = Field(..., max_length=64, description="a policy id from GET /api/policies")


class ImproveRequest(BaseModel):
    targets: int = Field(50, ge=1, le=500, description="fresh uniform R_val targets per round")
    verify: int = Field(8, ge=1, le=32, description="candidates sampled and checked per target")
    rounds: int = Field(1, ge=1, le=5)
    iters: int = Field(400, ge=1, le=20_000, description="fine-tuning steps per round")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    check: bool = Field(True, description="check the result on the app's fixed targets against the policy in use")
    adopt: bool | None = Field(None, description="a basin policy keeps the grasps found where its open-loop choice "
                                                 "missed as new demos (default: yes for a basin policy in use)")


class TrainRequest(BaseModel):
    preset: str = Field("custom", pattern="^(quick|shipped|custom)$",
                        description="quick: fine-tune the policy in use (400 steps); shipped: the shipped recipe "
                                    "from scratch (20 000 steps); custom: `model` and `iters`")
    model: str = Field("light", description="light | paper | mlp | cnn | transformer | nearest | basin (preset custom)")
    iters: int = Field(APP_ITERS, ge=1, le=MAX_ITERS, description="optimiser steps (preset custom)")
    check: bool = Field(True, description="check the result on the app's fixed targets against the policy in use")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    lr: float | None = Field(None, gt=0, le=1.0, allow_inf_nan=False)
    device: str = Field("cpu", pattern=f"^({'|'.join(DEVICES)})$",
                        description="where to train: cpu, auto (CUDA when torch sees one) or cuda")
    exclude_bad: bool = Field(False, description="leave out the demos labelled bad")

