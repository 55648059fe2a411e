"""Reading .rrd recordings back (rerun 0.41: RrdReader -> chunks -> record batches)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path


def read_entities(path: str | Path) -> dict[str, set[str]]:
    """Map each entity path in a recording to the set of component columns logged on it."""
    import rerun.chunk as rrc

    out: dict[str, set[str]] = defaultdict(set)
    for chunk in rrc.RrdReader(str(path)).stream().to_chunks():
        batch = chunk.to_record_batch()
        out[str(chunk.entity_path)].update(n for n in batch.schema.names if ":" in n)
    return dict(out)


def read_column(path: str | Path, entity: str, column: str) -> list:
    """All values of one component column of one entity, in logging order."""
    import rerun.chunk as rrc

    values = []
    for chunk in rrc.RrdReader(str(path)).stream().to_chunks():
        if str(chunk.entity_path) != entity:
            continue
        batch = chunk.to_record_batch()
        if column in batch.schema.names:
            values.extend(batch.column(column).to_pylist())
    return values
