"""An independent reading of which firmware limits are in force at each line of a timed file."""

from gcode_fbs.output.firmware_lines import HEADER_TAG, INSERTED_TAG, NORMAL_TAG, is_limit_line


def limit_states(lines: list[str]) -> list[str]:
    """'raised', 'mixed' or 'normal' in force when each line runs (a line sets it from the next on).

    A raised-tag line raises, a normal-tag line restores (the source's own limit lines replayed
    after them are normal values too); a source limit line met while raised leaves some limits
    raised and some not: 'mixed'.
    """
    state = "normal"
    out = []
    for ln in lines:
        out.append(state)
        if ln.endswith(INSERTED_TAG):
            state = "raised"
        elif ln.endswith(NORMAL_TAG):
            state = "normal"
        elif state == "raised" and is_limit_line(ln.encode()):
            state = "mixed"
    return out


def is_tag_line(ln: str) -> bool:
    return ln.endswith((INSERTED_TAG, NORMAL_TAG, HEADER_TAG))
