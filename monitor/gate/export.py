"""An approved proposal as a model file, for a controller the monitor does not drive.

A vendor MPC takes its model from its own engineering tool, not from our bus, so the
gate can hand the engineer the approved model in the documented model-file format:
the base model with the proposal's elements, version ``base_version + 1``, and an
``approval`` table beside it (proposal, evidence, audit trail and the signed
envelopes) so
the file carries the reason for every changed number.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from monitor.errors import ConfigError
from monitor.gate.approval import approved_elements, operating_point_from
from monitor.store.database import Store
from monitor.store.signatures import proposal_envelope
from sim.model import Element, ModelMatrix
from sim.model_file import model_file_dict, write_model_file

__all__ = ["EXPORTABLE_STATES", "approved_model_document", "export_approved"]

EXPORTABLE_STATES = ("approved", "applied")
"""Only a proposal an engineer approved becomes a model file."""


def approved_model_document(
    store: Store, pid: str, approval_bundle: bytes | None = None
) -> dict[str, Any]:
    """The model-file document of approved proposal ``pid`` with its approval record.

    ``approval_bundle`` is the signed bundle ``mpm approve`` published (the monitor's
    proposal envelope and the approver's envelope); without it the record carries the
    monitor's signed proposal envelope from the store, if there is one.
    """
    proposal = store.proposal(pid)
    if proposal.state not in EXPORTABLE_STATES:
        raise ConfigError(
            f"proposal {pid} is {proposal.state}: only an approved proposal is exported"
        )
    base = ModelMatrix.from_dict(proposal.base_model["model"])
    approved = approved_elements(proposal)
    model = base.with_elements(
        {n: Element(**approved[n]) for n in proposal.elements if n in approved}
    )
    evidence = store.evidence(pid)
    decisions = store.decisions(pid)
    approval = {
        "proposal": proposal.as_dict(),
        "evidence": evidence[-1] if evidence else None,
        "audit": decisions,
        "signature": _signature(store, pid, approval_bundle),
    }
    return model_file_dict(
        model,
        operating_point_from(proposal.base_model),
        plant=proposal.plant,
        description=(
            f"{proposal.plant} model v{model.version}: proposal {pid} "
            f"({', '.join(proposal.flagged)}) applied to v{proposal.base_version}"
        ),
        approval=approval,
    )


def _signature(store: Store, pid: str, approval_bundle: bytes | None) -> dict[str, Any] | None:
    if approval_bundle is not None:
        signed: dict[str, Any] = json.loads(approval_bundle)
        return signed
    envelope = proposal_envelope(store, pid)
    return None if envelope is None else {"proposal": json.loads(envelope)}


def export_approved(
    store: Store, pid: str, directory: Path | str, approval_bundle: bytes | None = None
) -> Path:
    """Write ``<plant>-v<version>-<proposal>.json`` into ``directory``; its path."""
    doc = approved_model_document(store, pid, approval_bundle)
    out_dir = Path(directory)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = f"{doc['plant']}-v{doc['version']}-{pid}.json"
    return write_model_file(out_dir / name, doc)
