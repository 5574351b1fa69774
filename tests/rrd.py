"""Reading .rrd files back with Rerun's own reader (rerun.chunk.RrdReader), for tests."""

import numpy as np


def chunks_of(path):
    from rerun.chunk import RrdReader

    return RrdReader(str(path)).stream().to_chunks()


def entities(path):
    return {str(c.entity_path) for c in chunks_of(path)}


def by_frame(path, entity, column):
    """{frame: value of `column`} for the non-static rows of `entity`."""
    out = {}
    for c in chunks_of(path):
        if str(c.entity_path) != entity or c.is_static:
            continue
        b = c.to_record_batch()
        if column not in b.schema.names:
            continue
        for f, v in zip(b.column("frame").to_pylist(), b.column(column).to_pylist()):
            out[f] = v
    return out


def last_positions(path, entity):
    """(frame, positions) of the entity's last frame."""
    rows = by_frame(path, entity, "Points3D:positions")
    if not rows:
        return -1, None
    f = max(rows)
    return f, np.array(rows[f], dtype=np.float32)
