"""The split of the shared face data (ORL, 40 people) by person, so the simulator's faces are real
photos of people the face model never saw (issue 11): the shipped face model (detection space,
verifier, identification space and its background model) is trained on MODEL_PEOPLE only; the
simulator's people wear photos of SIM_PEOPLE, and tests that enrol or reject "new" people at the
service use SIM_PEOPLE too. One place, imported by the training tool, the simulator and the tests."""
from __future__ import annotations

from pathlib import Path

#: the shared data folder, relative to the repository root (absent on an end user's machine)
DATA_DIR = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
ORL_DIR = DATA_DIR / "faces" / "orl"

#: held out of the shipped face model: the simulator's people and the service tests' new people
SIM_PEOPLE: tuple[str, ...] = tuple(f"s{i}" for i in range(1, 11))
#: the only people the shipped face model (and verifier) is trained on
MODEL_PEOPLE: tuple[str, ...] = tuple(f"s{i}" for i in range(11, 41))


def model_people(people: dict) -> dict:
    """`people` (name -> images, ORL layout) restricted to MODEL_PEOPLE (the training side)."""
    return {n: v for n, v in people.items() if n in MODEL_PEOPLE}


def sim_people(people: dict) -> dict:
    """`people` restricted to SIM_PEOPLE (the simulator's side), in SIM_PEOPLE's order."""
    return {n: people[n] for n in SIM_PEOPLE if n in people}
