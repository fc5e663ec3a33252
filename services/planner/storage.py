"""The planner's inputs from the document store: task properties, durations and synergies of a cell."""
from __future__ import annotations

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
    if source == "cell_model":
        docs = cell_model.find(store, cell, bare=True)
        if any(d.get("nominal") for d in docs):
            return CellModel.from_cell_model(docs, task_durations.find(store, cell, bare=True))
    model = _paper_model(store, cell)
    if source == "cell_model":
        model.warnings.append("no cell model in the store yet (the statistics service writes it from the stored "
                              "results): planned with the paper's durations and synergies")
    return model


def _paper_model(store: st.Store, cell: str | None) -> CellModel:
    durations = task_durations.find(store, cell, bare=True)
    if not durations:
        raise PlanningError(f"no task durations in the store for cell {cell or store.cfg.cell!r}: import them "
                            f"(hrc import) or learn them (hrc experiment learn)")
    synergies = task_synergies.find(store, cell, bare=True)
    model = CellModel.from_documents(durations, synergies)
    model.info = {"source": "paper"}
    return model

