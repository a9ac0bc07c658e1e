"""The generated estimator on an emulated Cortex-M4F (``mhe-qp bench-c --target cortex-m4f``).

The package is cross-compiled with ``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb
-mfpu=fpv4-sp-d16 -mfloat-abi=hard -O2`` (newlib's libm), linked bare-metal (no start-up
code: flash at 0, RAM at 0x2000_0000) and run in unicorn's Cortex-M4 (``pip install
unicorn``, the ``[arm]`` extra). ``<prefix>_init`` and ``<prefix>_step`` are called directly
(AAPCS with hard float: pointers in r0–r3 and on the stack, floats in s0, s1); a code hook
counts every instruction executed between the call and its return, libm included, so the
count per step is exact for this build. Cycles are not modelled (unicorn has no pipeline):
on the M4, most integer and single-precision FPU instructions take one cycle, loads and
stores one or two, taken branches two to four, VDIV/VSQRT 14, so the cycle count is about
1–1.5× the instruction count with zero-wait-state memory.
"""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mhe_qp.codegen.errors import CodegenError, CompileError

__all__ = [
    "CORTEX_M4F_FLAGS",
    "CortexM4",
    "TargetUnavailableError",
    "cross_compile",
    "target_available",
]

#: Flags of the Cortex-M4F build (single-precision FPU, hard-float ABI).
CORTEX_M4F_FLAGS = (
    "-mcpu=cortex-m4",
    "-mthumb",
    "-mfpu=fpv4-sp-d16",
    "-mfloat-abi=hard",
    "-O2",
)
STRICT = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
_CC = "arm-none-eabi-gcc"
_FLASH, _FLASH_SIZE = 0x0000_0000, 0x0010_0000
_RAM, _RAM_SIZE = 0x2000_0000, 0x0004_0000
_STATE = _RAM + 0x0002_0000
_IO = _RAM + 0x0003_0000
_STACK_TOP = _RAM + _RAM_SIZE - 0x100
_RETURN = _FLASH + _FLASH_SIZE - 0x100  # the magic return address the emulation stops at

_LINKER_SCRIPT = """\
MEMORY { FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 1M
         RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 128K }
SECTIONS {
  .text : { *(.text*) *(.rodata*) *(.glue_7*) *(.eh_frame*) } > FLASH
  .ARM.exidx : { *(.ARM.exidx*) } > FLASH
  .data : { *(.data*) } > RAM AT > FLASH
  .bss (NOLOAD) : { *(.bss*) *(COMMON) } > RAM
}
"""


class TargetUnavailableError(CodegenError, RuntimeError):
    """The cross toolchain or the emulator is not installed."""


def target_available() -> str | None:
    """None when the Cortex-M4F target can run here, else what is missing."""
    if shutil.which(_CC) is None:
        return f"{_CC} not found (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"
    try:
        import unicorn  # noqa: F401
    except ImportError:
        return "the unicorn emulator is not installed (pip install 'mhe-qp[arm]')"
    return None


def _run(cmd: list[str], cwd: Path) -> str:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    if proc.returncode != 0 or proc.stderr.strip():
        raise CompileError(f"{' '.join(cmd)} failed: {(proc.stderr or proc.stdout)[:2000]}")
    return proc.stdout


@dataclass(frozen=True)
class CrossBuild:
    """A linked Cortex-M4F image of one generated package."""

    elf: Path
    text_bytes: int  # .text of the estimator's own objects (libm not included)
    linked_text_bytes: int  # .text of the linked image, newlib's libm included
    symbols: dict


def cross_compile(out_dir: Path, sources: tuple[str, ...], prefix: str) -> CrossBuild:
    """Compile ``sources`` strictly for the Cortex-M4F and link a bare-metal image.

    Raises
    ------
    TargetUnavailableError
        Without the toolchain.
    CompileError
        On any warning or error.
    """
    if shutil.which(_CC) is None:
        raise TargetUnavailableError(f"{_CC} not found")
    out_dir = Path(out_dir)
    objs = []
    for src in sources:
        obj = Path(src).with_suffix(".m4.o").name
        _run([_CC, *STRICT, *CORTEX_M4F_FLAGS, "-c", src, "-o", obj], out_dir)
        objs.append(obj)
    (out_dir / "m4.ld").write_text(_LINKER_SCRIPT)
    _run(
        [
            _CC,
            *CORTEX_M4F_FLAGS,
            "-nostartfiles",
            "--specs=nosys.specs",
            "-T",
            "m4.ld",
            f"-Wl,-e,{prefix}_step",
            "-Wl,--gc-sections",
            f"-Wl,-u,{prefix}_init",
            f"-Wl,-u,{prefix}_state_size",
            *objs,
            "-lm",
            "-o",
            "m4.elf",
        ],
        out_dir,
    )
    size = shutil.which("arm-none-eabi-size") or "arm-none-eabi-size"
    rows = _run([size, *objs, "m4.elf"], out_dir).splitlines()[1:]
    texts = [int(r.split()[0]) for r in rows]
    nm = _run(["arm-none-eabi-nm", "m4.elf"], out_dir)
    syms = {}
    for line in nm.splitlines():
        m = re.match(r"^([0-9a-f]+) [TtDdBbRr] (\S+)$", line)
        if m:
            syms[m.group(2)] = int(m.group(1), 16)
    for sec in (".text", ".data"):
        _run(
            ["arm-none-eabi-objcopy", "-O", "binary", "-j", sec, "m4.elf", f"m4{sec}.bin"],
            out_dir,
        )
    return CrossBuild(out_dir / "m4.elf", sum(texts[:-1]), texts[-1], syms)


class CortexM4:
    """The cross-built estimator in unicorn's Cortex-M4, one state, float API.

    Parameters
    ----------
    build : CrossBuild
    prefix : str
    """

    def __init__(self, build: CrossBuild, prefix: str) -> None:
        try:
            import unicorn
            from unicorn import arm_const as arm
        except ImportError as exc:
            raise TargetUnavailableError("pip install unicorn") from exc
        self._arm = arm
        uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(arm.UC_CPU_ARM_CORTEX_M4)
        uc.mem_map(_FLASH, _FLASH_SIZE)
        uc.mem_map(_RAM, _RAM_SIZE)
        d = build.elf.parent
        uc.mem_write(_FLASH, (d / "m4.text.bin").read_bytes())
        data = (d / "m4.data.bin").read_bytes()
        if data:
            uc.mem_write(_RAM, data)
        self._uc = uc
        self._count = 0

        def hook(_uc, _addr, _size, _data) -> None:
            self._count += 1

        uc.hook_add(unicorn.UC_HOOK_CODE, hook)
        self._fn = {
            name: build.symbols[f"{prefix}_{name}"] for name in ("init", "step", "state_size")
        }
        self.state_bytes, _ = self._call("state_size")
        if self.state_bytes > _IO - _STATE:
            raise CodegenError(f"state of {self.state_bytes} bytes does not fit the test RAM")

    def _call(self, name: str, regs: tuple = (), floats: tuple = ()) -> tuple[int, int]:
        arm, uc = self._arm, self._uc
        r_regs = (arm.UC_ARM_REG_R0, arm.UC_ARM_REG_R1, arm.UC_ARM_REG_R2, arm.UC_ARM_REG_R3)
        for reg, v in zip(r_regs[: len(regs)], regs, strict=True):
            uc.reg_write(reg, v)
        s_regs = (arm.UC_ARM_REG_S0, arm.UC_ARM_REG_S1)
        for reg, v in zip(s_regs[: len(floats)], floats, strict=True):
            uc.reg_write(reg, struct.unpack("<I", struct.pack("<f", v))[0])
        uc.reg_write(arm.UC_ARM_REG_SP, _STACK_TOP)
        uc.reg_write(arm.UC_ARM_REG_LR, _RETURN | 1)
        self._count = 0
        uc.emu_start(self._fn[name] | 1, _RETURN)
        return uc.reg_read(arm.UC_ARM_REG_R0), self._count

    def reset(self, theta0: float = 0.0, omega0: float = 0.0) -> None:
        """``<prefix>_init`` (rad, rad/s)."""
        self._call("init", (_STATE,), (theta0, omega0))

    def run(self, i_ab: np.ndarray, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray, ...]:
        """``<prefix>_step`` over a stream.

        Returns
        -------
        theta_e : ndarray
            Electrical angle (rad).
        status : ndarray of int
        instructions : ndarray of int
            Instructions executed by each call.
        """
        n = len(i_ab)
        th = np.empty(n)
        st = np.empty(n, dtype=int)
        ins = np.empty(n, dtype=int)
        uc = self._uc
        uc.mem_write(_STACK_TOP, struct.pack("<I", _IO + 24))  # 5th argument: &omega_e
        for k in range(n):
            uc.mem_write(_IO, struct.pack("<4f", *i_ab[k], *u_prev[k]))
            r, c = self._call("step", (_STATE, _IO, _IO + 8, _IO + 16))
            st[k] = r - (1 << 32) if r & 0x8000_0000 else r
            ins[k] = c
            th[k] = struct.unpack("<f", uc.mem_read(_IO + 16, 4))[0]
        return th, st, ins


#: Instructions per ``<prefix>_step`` on the Cortex-M4F (float, default weights and motor),
#: measured with ``mhe-qp bench-c --target cortex-m4f --horizons 1,2,5,10,20 --steps 400``
#: (mhe-qp 0.1.0, arm-none-eabi-gcc 12.2, newlib 4.3, unicorn 2.1.4); the generated
#: README quotes them. Re-measure after a change of the templates or the kernels.
MEASURED_M4F: dict[str, dict[int, int]] = {
    "paper": {1: 538, 2: 734, 5: 1207, 10: 1958, 20: 3463},
    "fullspace": {1: 622, 2: 875, 5: 1470, 10: 2435, 20: 4336},
    "condensed": {1: 550, 2: 603, 5: 771, 10: 1086, 20: 1749},
    "condensed-kf": {1: 553, 2: 605, 5: 773, 10: 1086, 20: 1742},
    "noise": {1: 747, 2: 1785, 5: 3697, 10: 6880, 20: 13265},
    # the default speed-state MHE (codegen.speed_mhe): ψ_f and load-torque states, gate 4, ψ_f
    # hold, mirror start, start-up model, as codegen writes it and bench-c builds it (the mean
    # after the two-start phase); `mhe-qp bench-c --target cortex-m4f --formulations nonlinear
    # --horizons 1,2,5,10,20 --steps 2000`, same tools
    "nonlinear": {1: 3244, 2: 4339, 5: 7574, 10: 12956, 20: 23713},
}
#: The largest step of the speed-state MHE's two-start phase (the mirror start, both estimators
#: until the pick; bench-c's ``max instr``) when the pick comes at its latest, 50 ms after the
#: reset (as at standstill): the same command with ``--set nonlinear.mirror_margin=0``. Both
#: starts then run the start-up model's 20 ms and 30 ms of the model's own steps.
MEASURED_M4F_PHASE: dict[str, dict[int, int]] = {
    "nonlinear": {1: 7742, 2: 9950, 5: 16476, 10: 27334, 20: 49043},
}


def m4f_readme_values(formulation: str, horizon: int, mhz: float = 168.0, period_us: float = 100.0):
    """README values: the package's own count (or None) and its formulation's table.

    Rows are (N, instructions, % of the period) and, where the formulation has a two-start
    phase (:data:`MEASURED_M4F_PHASE`), its largest step and % as well.
    """
    table = MEASURED_M4F.get(formulation, {})
    phase = MEASURED_M4F_PHASE.get(formulation, {})
    cycles_per_period = mhz * period_us

    def pct(ins: int, scale: float = 1.0) -> str:
        return f"{100 * scale * ins / cycles_per_period:.1f}"

    rows = []
    for n, ins in sorted(table.items()):
        row = (n, f"{ins:,}", pct(ins))
        if n in phase:
            row += (f"{phase[n]:,}", pct(phase[n]))
        rows.append(row)
    ins = table.get(int(horizon))
    if ins is None:
        return None, rows
    own = {
        "instructions": f"{ins:,}",
        "us_lo": f"{ins / mhz:.1f}",
        "us_hi": f"{1.5 * ins / mhz:.1f}",
        "pct_lo": pct(ins),
        "pct_hi": pct(ins, 1.5),
    }
    p = phase.get(int(horizon))
    if p is not None:
        own.update(phase_instructions=f"{p:,}", phase_pct_lo=pct(p), phase_pct_hi=pct(p, 1.5))
    return own, rows
