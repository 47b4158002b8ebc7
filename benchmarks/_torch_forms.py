"""The forms a PyTorch user would write for a baseline, shared by the benchmarks.

Each form is ``(channels_last, compile_mode)``: the model's memory format and the
``torch.compile`` mode (``None``: eager). ``cuda-graphs`` is ``mode="reduce-overhead"``
(inductor's CUDA graphs). Every form runs with TF32 convolutions and matmuls
(:func:`prepare`), the precision XLA uses for float32 on the same GPU; bf16
autocast is the benchmarks' ``--dtype bfloat16``. Importing this module does not
import torch.
"""

from __future__ import annotations

FORMS = {
    "eager": (False, None),
    "channels-last": (True, None),
    "compile": (True, "default"),
    "max-autotune": (True, "max-autotune"),
    "cuda-graphs": (True, "reduce-overhead"),
}


def add_argument(parser, default: str = "eager") -> None:
    """``--torch-forms NAME,...`` (``all``: every form) on ``parser``."""
    parser.add_argument(
        "--torch-forms",
        default=default,
        help=f"comma-separated PyTorch baseline forms ({', '.join(FORMS)}; 'all': "
        f"every one; default {default}); the fastest is the denominator",
    )


def parse(value: str, parser) -> list[str]:
    """The form names of ``--torch-forms`` (``parser.error`` names an unknown one)."""
    names = [n for n in value.split(",") if n]
    if names == ["all"]:
        return list(FORMS)
    unknown = [n for n in names if n not in FORMS]
    if unknown or not names:
        parser.error(
            f"--torch-forms: unknown form(s) {unknown or [value]} "
            f"(known: {', '.join(FORMS)}, all)"
        )
    return names


def describe(name: str, layout: bool = True) -> str:
    """How form ``name`` runs, for a table label: ``"eager, channels_last"``,
    ``"torch.compile reduce-overhead: CUDA graphs, channels_last"``, ...; without
    ``layout``, its memory format left out (a model without convolutions)."""
    channels_last, mode = FORMS[name]
    layout = ", channels_last" if channels_last and layout else ""
    if mode is None:
        return f"eager{layout}"
    if mode == "reduce-overhead":
        return f"torch.compile reduce-overhead: CUDA graphs{layout}"
    return f"torch.compile {mode}{layout}"


def label(name: str) -> str:
    """The table label of a form."""
    return f"PyTorch reference ({describe(name)})"


def prepare(name: str, device: str):
    """Before timing form ``name`` on ``device``: TF32 for float32 convolutions and
    matmuls (as XLA on the GPU), a fresh peak-memory count; returns the memory
    format of its model and inputs."""
    import torch

    torch.backends.cuda.matmul.allow_tf32 = True
    torch.backends.cudnn.allow_tf32 = True
    torch.set_float32_matmul_precision("high")
    if device == "cuda":
        torch.cuda.reset_peak_memory_stats()
    return torch.channels_last if FORMS[name][0] else torch.contiguous_format


def begin_step(name: str) -> None:
    """At the start of each timed step: a compiled form's CUDA graphs may reuse
    the previous step's outputs from here on."""
    import torch

    if FORMS[name][1] is not None:
        torch.compiler.cudagraph_mark_step_begin()


def compile_model(model, name: str):
    """``model`` as form ``name`` runs it (compiled, or itself for eager)."""
    import torch

    mode = FORMS[name][1]
    return model if mode is None else torch.compile(model, mode=mode)
