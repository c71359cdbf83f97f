"""The deepmaxq Domain: the env factory, the hierarchy, the kwargs schema. Evaluation, traces,
neural features and checkpoints come from deepmaxq's defaults."""

from pydantic import BaseModel, ConfigDict, Field

from deepmaxq import Domain

from firefighters.env import FirefightersEnv
from firefighters.hierarchy import firefighters_hierarchy


class Kwargs(BaseModel):
    model_config = ConfigDict(extra="forbid")
    length: int = Field(9, ge=2, le=50)
    max_steps: int = Field(100, ge=1)


def domain() -> Domain:
    return Domain(
        name="firefighters",
        make_env=lambda kw: FirefightersEnv(kw.length, kw.max_steps),
        hierarchy=lambda kw: firefighters_hierarchy(),
        n_agents=2,
        kwargs=Kwargs,
    )
