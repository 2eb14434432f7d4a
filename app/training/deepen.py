"""Start a deeper EfficientNet-Lite student from a trained shallower one (issue 34: the larger encoders).

Lite1 is Lite0 with one more stride-1 residual block at the end of each of stages 2 to 6: the same channel widths,
stem and decode head (``app.ml.architectures``). :func:`deepen` loads every weight of the trained
shallower model into its place in the deeper one (stem, head, and each stage's blocks in order); each added block
keeps the deeper network's ImageNet weights, but the scale and shift of its last BatchNorm (after the projection,
before the residual sum) are set to zero, so its branch adds nothing and the deeper network computes exactly the
trained one's function at the start (Net2DeeperNet, Chen et al. 2016; zero-initialised residuals, Goyal et al.
2017). Training then finds what the added depth is for: the zero scale still gets a gradient (the normalised
projection), and through it the block's other weights.

A stage begins at a block whose input and output widths differ or whose stride is not the integer 1 (the
EfficientNet code builds each stage's repeats with stride 1 and equal widths, and only those add their input).
"""

from __future__ import annotations

import torch

from app.ml.architectures import LiteSegFormer


def stages(model: LiteSegFormer) -> list[list[int]]:
    """``model``'s encoder blocks grouped by stage: a list of block indices per stage, in order."""
    out: list[list[int]] = []
    for i, block in enumerate(model.blocks):
        args = block._block_args
        if not out or args.input_filters != args.output_filters or args.stride != 1:
            out.append([])
        out[-1].append(i)
    return out


def block_map(source: LiteSegFormer, target: LiteSegFormer) -> tuple[dict[int, int], list[int]]:
    """(target block -> source block, the target's added blocks): each stage's first source blocks go to the
    first target blocks of the same stage; a stage's remaining target blocks are the added ones. ValueError when
    the two encoders do not nest (another number of stages, fewer blocks in a target stage, other shapes)."""
    src, dst = stages(source), stages(target)
    if len(src) != len(dst):
        raise ValueError(f"encoders do not nest: {len(src)} stages against {len(dst)}")
    mapping, added = {}, []
    for s, (a, b) in enumerate(zip(src, dst)):
        if len(b) < len(a):
            raise ValueError(f"stage {s}: the target has {len(b)} blocks, fewer than the source's {len(a)}")
        mapping |= dict(zip(b, a))
        added += b[len(a):]
    for j, i in mapping.items():
        want = {k: v.shape for k, v in source.blocks[i].state_dict().items()}
        got = {k: v.shape for k, v in target.blocks[j].state_dict().items()}
        if want != got:
            raise ValueError(f"block {i} of the source and block {j} of the target differ in shape")
    for j in added:
        args = target.blocks[j]._block_args
        if args.input_filters != args.output_filters or args.stride != 1 or not target.blocks[j].id_skip:
            raise ValueError(f"added block {j} is not a residual block: it cannot start as the identity")
    return mapping, added


def deepen(model: torch.nn.Module, source: torch.nn.Module) -> dict:
    """Load the trained shallower ``source`` into the deeper ``model`` (in place; see the module docstring) and
    return what was done: ``{"mapped": {target block: source block}, "added": [target blocks]}``."""
    if not isinstance(source, LiteSegFormer) or not isinstance(model, LiteSegFormer):
        raise ValueError("only EfficientNet-Lite encoders can be deepened")
    mapping, added = block_map(source, model)
    state = model.state_dict()
    for key, value in source.state_dict().items():
        if not key.startswith("blocks."):
            state[key] = value.clone()
    for j, i in mapping.items():
        for key, value in source.blocks[i].state_dict().items():
            state[f"blocks.{j}.{key}"] = value.clone()
    for j in added:
        state[f"blocks.{j}._bn2.weight"] = torch.zeros_like(state[f"blocks.{j}._bn2.weight"])
        state[f"blocks.{j}._bn2.bias"] = torch.zeros_like(state[f"blocks.{j}._bn2.bias"])
    model.load_state_dict(state)
    return {"mapped": mapping, "added": added}
