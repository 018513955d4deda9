"""Restoration: regularised inversion of g = Gamma albedo + b (issue 3).

``restore(image, operator, method="tv")`` is the front function; :data:`METHODS` maps
method names to solvers. Batch restoration of surveys is in :mod:`uwlab.restore.batch`
(``uwlab restore``), geometry per image in :mod:`uwlab.restore.geometry`.
"""

from uwlab.restore.solvers import DEFAULT_CLIP, METHODS, RestoreResult, restore

__all__ = ["DEFAULT_CLIP", "METHODS", "RestoreResult", "restore"]
