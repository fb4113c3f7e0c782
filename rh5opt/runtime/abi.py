"""Names the C runtime's ABI numbers (``csrc/rh5_runtime.h``), for every caller of it.

``BLOCKS`` is the order of a knot structure's derivative blocks (bit ``i`` of
``rh5_structure.blocks`` is ``BLOCKS[i]``; :mod:`rh5opt.knots` emits them in this order),
``KINDS`` the values of ``rh5_structure.kind``.
"""

#: Blocks that a knot's ``diff`` may output, in this order.
BLOCKS = ("M", "J", "dr", "Jq_int", "Jv_int", "g_z", "g_d", "H_zz", "H_zd", "H_dd")

#: ``rh5_structure.kind`` of each knot kind.
KINDS = {"running": 0, "impulse": 1, "terminal": 2}


def block_mask(blocks) -> int:
    """``rh5_structure.blocks``: the bit of every block present."""
    mask = 0
    for name in blocks:
        mask |= 1 << BLOCKS.index(name)
    return mask
