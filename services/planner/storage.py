"""The planner's inputs from the document store: task properties, durations and synergies of a cell."""
from __future__ import annotations

import time

from services.runtime import store as st
from services.runtime.collections import cell_model, task_durations, task_properties, task_synergies

from .errors import PlanningError
from .goal import TaskProperties, task_properties_from_documents
from .model import CellModel


def load_properties(store: st.Store, cell: str | None = None) -> dict[str, TaskProperties]:
    docs = task_properties.find(store, cell, bare=True)
    if not docs:
        raise PlanningError(f"no task properties in the store for cell {cell or store.cfg.cell!r}: import them "
                            f"(hrc import) or start the executor, which registers its skills")
    return task_properties_from_documents(docs)


MODEL_SOURCES = ("cell_model", "paper")
# What plans are made with unless a request says: the cell model, since it predicts the simulated
# cell's mean makespans within 3 % (hrc experiment compare --runs 30 on fresh stacks, issue 13; the
# README has the figures). The paper's values, the authors' computation, stay selectable; read with
# the planner's rate law they are an approximation (statistics README).
DEFAULT_MODEL = "cell_model"


def load_model(store: st.Store, cell: str | None = None, source: str = DEFAULT_MODEL) -> CellModel:
    """The cell's learned model: the statistics' cell model, or the paper's durations and
    synergies (`source="paper"`, and the fallback while no cell model is stored, with a warning);
    PlanningError when it has no durations yet."""
    if source not in MODEL_SOURCES:
        raise PlanningError(f"unknown model {source!r}; expected one of {', '.join(MODEL_SOURCES)}")
    if source == "paper":
        return _paper_model(store, cell)
    docs, durations, missing = _whole_cell_model(store, cell)
    if any(d.get("nominal") for d in docs) and not missing:
        return CellModel.from_cell_model(docs, durations)
    model = _paper_model(store, cell, durations)
    why = (f"the stored cell model lacks {', '.join(f'{a}:{n}' for a, n in sorted(missing)[:5])}, which have "
           f"durations" if missing else "no cell model in the store yet")
    model.warnings.append(f"{why} (the statistics service writes it from the stored results): planned with the "
                          f"paper's durations and synergies")
    return model


WHOLE_READS = 6    # reads of the cell model at most, READ_PAUSE s apart: a write of it takes a fraction of a second
READ_PAUSE = 0.2


def _whole_cell_model(store: st.Store, cell: str | None):
    """The cell model's documents as one write left them, the durations, and the tasks with an expected
    duration the model lacks. The statistics service writes the durations, then the model's documents
    one by one, so a read meanwhile sees part of a write: the first write's documents so far (a goal's
    task missing: the planner refused the goal), or two fits' stamps. Read again until the model covers
    the durations, from one fit."""
    for attempt in range(WHOLE_READS):
        docs = cell_model.find(store, cell, bare=True)
        durations = task_durations.find(store, cell, bare=True)
        if not docs:
            return docs, durations, set()
        missing = ({(d.get("agent"), d.get("name")) for d in durations if d.get("expected_duration") is not None}
                   - {(d.get("agent"), d.get("name")) for d in docs if d.get("nominal")})
        if (not missing and len({d.get("results") for d in docs}) == 1) or attempt == WHOLE_READS - 1:
            break
        time.sleep(READ_PAUSE)
    return docs, durations, missing


def _paper_model(store: st.Store, cell: str | None, durations: list[dict] | None = None) -> CellModel:
    """durations: the cell's task_durations if just read."""
    if durations is None:
        durations = task_durations.find(store, cell, bare=True)
    if not durations:
        raise PlanningError(f"no task durations in the store for cell {cell or store.cfg.cell!r}: import them "
                            f"(hrc import) or learn them (hrc experiment learn)")
    synergies = task_synergies.find(store, cell, bare=True)
    model = CellModel.from_documents(durations, synergies)
    model.info = {"source": "paper"}
    return model

