"""Choosing the Mitsuba variant: an LLVM (vectorised CPU) variant when a usable
libLLVM is found, else ``scalar_rgb``.

Dr.Jit's LLVM backend loads libLLVM at run time and needs a recent one
(Debian 12's 14/15 are refused: "requires LLVM 15 or newer for opaque
pointer support", and 15 is unreliable; 16+ works, 19 is tested). The search
order is:

1. ``DRJIT_LIBLLVM_PATH`` if it is set and names an existing file;
2. standard places: ``/usr/lib/x86_64-linux-gnu/libLLVM-*.so``,
   ``/usr/lib/llvm-*/lib/libLLVM*.so``, ``/usr/local/lib/libLLVM*.so``,
   newest version first, versions below :data:`MIN_LLVM` skipped.

``AQUASTEREO_MITSUBA_VARIANT`` forces a variant (e.g. ``scalar_rgb``).
:func:`select_variant` calls ``mi.set_variant`` and remembers the result, so
calling it again is free and returns the same :class:`VariantInfo` (which
``aquastereo info`` prints).
"""

from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass

from ..errors import InputError

#: Oldest libLLVM major version that Dr.Jit's LLVM backend accepts reliably.
MIN_LLVM = 16

#: LLVM variants to try, most preferred first; the first one the wheel has wins.
LLVM_VARIANTS = ("llvm_ad_rgb", "llvm_rgb")
SCALAR_VARIANT = "scalar_rgb"

_LLVM_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM-*.so*",
    "/usr/lib/x86_64-linux-gnu/libLLVM.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
    "/usr/local/opt/llvm/lib/libLLVM.dylib",
)


@dataclass(frozen=True)
class VariantInfo:
    """The Mitsuba variant in use, the libLLVM it runs on, and why it was chosen."""

    variant: str
    llvm_path: str | None
    reason: str

    def to_dict(self) -> dict[str, str | None]:
        return {"variant": self.variant, "llvm_path": self.llvm_path, "reason": self.reason}


_selected: VariantInfo | None = None


def _llvm_version(path: str) -> int | None:
    """Major version read from the file name or its parent folder, None if unknown."""
    for text in (os.path.basename(os.path.realpath(path)), os.path.basename(path), path):
        m = (re.search(r"libLLVM-(\d+)", text) or re.search(r"\.so\.(\d+)", text)
             or re.search(r"llvm-(\d+)", text))
        if m:
            return int(m.group(1))
    return None


def find_libllvm() -> tuple[str | None, str]:
    """The libLLVM to use and a sentence saying how it was found (or why none was)."""
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if os.path.isfile(env):
            return env, f"DRJIT_LIBLLVM_PATH={env}"
        env_note = f"DRJIT_LIBLLVM_PATH={env} does not exist; "
    else:
        env_note = ""
    found: list[tuple[int, str]] = []
    too_old: list[str] = []
    for pattern in _LLVM_GLOBS:
        for path in sorted(glob.glob(pattern)):
            if not os.path.isfile(path):
                continue
            version = _llvm_version(path)
            if version is None:
                continue
            if version < MIN_LLVM:
                too_old.append(f"{path} (LLVM {version})")
                continue
            found.append((version, path))
    if found:
        found.sort(key=lambda vp: (-vp[0], len(vp[1])))
        version, path = found[0]
        return path, f"{env_note}found LLVM {version} at {path}"
    old = f"; too old (need {MIN_LLVM}+): {', '.join(too_old)}" if too_old else ""
    return None, f"{env_note}no libLLVM {MIN_LLVM}+ found{old}"


def available_variants() -> list[str]:
    """The variants compiled into the installed Mitsuba wheel."""
    import mitsuba as mi

    return list(mi.variants())


def select_variant(prefer: str | None = None) -> VariantInfo:
    """Pick and set the Mitsuba variant once per process; later calls return the same.

    Args:
        prefer: a variant name to use instead of the automatic choice (also
            settable through ``AQUASTEREO_MITSUBA_VARIANT``). A different
            ``prefer`` on a later call switches the variant.

    Returns:
        :class:`VariantInfo` with the variant, the libLLVM path (None for
        scalar variants) and the reason.

    Raises:
        InputError: the preferred variant is not in the installed wheel.
    """
    global _selected
    import mitsuba as mi

    forced = prefer or os.environ.get("AQUASTEREO_MITSUBA_VARIANT") or None
    if _selected is not None and (forced is None or forced == _selected.variant):
        if mi.variant() != _selected.variant:
            mi.set_variant(_selected.variant)
        return _selected

    variants = available_variants()
    if forced is not None:
        if forced not in variants:
            raise InputError(f"Mitsuba variant {forced!r} is not in this build; available: {', '.join(variants)}")
        llvm_path = None
        reason = "requested"
        if forced.startswith("cuda_"):
            import drjit as dr

            if not dr.has_backend(dr.JitBackend.CUDA):
                raise InputError(f"Mitsuba variant {forced!r} needs a CUDA GPU and its driver, and none is usable "
                                 "here: unset AQUASTEREO_MITSUBA_VARIANT (an LLVM or the scalar variant is chosen)")
        if forced.startswith("llvm_"):
            llvm_path, how = find_libllvm()
            if llvm_path is None:
                raise InputError(f"Mitsuba variant {forced!r} needs libLLVM: {how}")
            os.environ["DRJIT_LIBLLVM_PATH"] = llvm_path
            reason = f"requested; {how}"
        try:
            mi.set_variant(forced)
        except ImportError as exc:
            raise InputError(f"cannot use Mitsuba variant {forced!r}: {str(exc).splitlines()[0]}") from None
        _selected = VariantInfo(forced, llvm_path, reason)
        return _selected

    llvm_variant = next((v for v in LLVM_VARIANTS if v in variants), None)
    llvm_path, how = find_libllvm()
    if llvm_variant is not None and llvm_path is not None:
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm_path
        try:
            mi.set_variant(llvm_variant)
            _selected = VariantInfo(llvm_variant, llvm_path, how)
            return _selected
        except ImportError as exc:
            how = f"{how}, but it failed to load: {str(exc).splitlines()[0]}"
    elif llvm_variant is None:
        how = f"no LLVM variant in this Mitsuba build ({', '.join(variants)})"
    mi.set_variant(SCALAR_VARIANT)
    _selected = VariantInfo(SCALAR_VARIANT, None, f"fallback to {SCALAR_VARIANT}: {how}")
    return _selected
