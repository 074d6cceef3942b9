"""Evidence that accumulates across analysis windows, read through a change-point test.

One window judges an element on a few hours of data; the monitor watches for months.
:mod:`monitor.evidence.sequence` keeps, per element and parameter, the estimates of
disjoint windows and tests them for a change (onset unknown, change back included);
:mod:`monitor.evidence.budget` sets the threshold that holds the false-alarm rate per
plant and 30 days; :mod:`monitor.evidence.ledger` ties them to a plant's model in
force and gates the daemon's proposals on them.
"""

from monitor.evidence.budget import AlarmBudget
from monitor.evidence.ledger import ElementEvidence, EvidenceLedger, PlantEvidence
from monitor.evidence.sequence import Chain, Change, Entry

__all__ = [
    "AlarmBudget",
    "Chain",
    "Change",
    "ElementEvidence",
    "Entry",
    "EvidenceLedger",
    "PlantEvidence",
]
