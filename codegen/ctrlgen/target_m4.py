"""The generated controller on its target: a Cortex-M4 build run in an emulator (issue 11).

``build_image`` links the generated c/ with the harness of firmware_c/target/ into an ELF for
Cortex-M4 (arm-none-eabi-gcc; q31: soft-float ABI and checked free of floating point; float32:
FPv4-SP with the hard ABI and ``-ffp-contract=off``, so no fused multiply-add changes a result
behind the C's back).  ``M4Emulator`` loads it into the Unicorn engine (a Cortex-M4 CPU model) and
calls its functions with the AAPCS; every executed basic block is counted, and the estimate of
cycles comes from the executed instruction mix with :data:`CYCLES`.

The cycle table (Cortex-M4 Technical Reference Manual r0p1, table 3-1, zero wait states): data
processing, MUL/MLA/MLS and the long multiplies (SMULL, UMULL, SMLAL, UMLAL) 1 cycle; SDIV/UDIV
12 (the table gives 2 to 12: the worst case is taken); single loads and stores 2 (no credit for
pipelined neighbours); LDM/STM/PUSH/POP 1 + N registers; a taken branch 1 + P with the pipeline
refill P = 2 (the table's range is 1 to 3), a branch not taken 1; a POP or LDM that loads PC adds
P.  FPv4: VADD/VSUB/VMUL/VNEG/VABS/VCVT/VCMP/VMOV/VMRS 1, VMLA/VMLS/VFMA/VFMS/VNMLA/VNMLS 3,
VDIV/VSQRT 14, VLDR/VSTR 2, VLDM/VSTM/VPUSH/VPOP 1 + N.  Whether a block's closing branch was
taken is seen from the next block executed (it does not start at the fall-through address).
"""
from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.common.cache import cache_dir, cached_file, content_key
from codegen.common.cbuild import CORTEX_M4_FLAGS, BuildError, arm_tool, compiler_version
from codegen.common.resources import firmware_dir

FLASH, FLASH_SIZE = 0x0000_0000, 1 << 20
RAM, RAM_SIZE = 0x2000_0000, 128 << 10
IO, IO_SIZE = 0x3000_0000, 8 << 20           # scratch for batch buffers (not the target's memory)
SCS, SCS_SIZE = 0xE000_E000, 0x1000          # system control space (CPACR is written by the harness)
RETURN = 0x000F_FF00                          # a flash address no code occupies: a call returns here
STACK_FILL = 0xA5
P_REFILL = 2

# numeric -> compiler flags (CORTEX_M4_FLAGS is the q31 set the generated Makefile uses)
FLOAT32_FLAGS = tuple("-mfloat-abi=hard" if f == "-mfloat-abi=soft" else f for f in CORTEX_M4_FLAGS) + (
    "-mfpu=fpv4-sp-d16", "-ffp-contract=off")
ENTRY_POINTS = ("ivc_m4_init", "ivc_m4_start", "ivc_m4_enable", "ivc_m4_fpu_on", "ivc_m4_step",
                "ivc_hook_law_batch", "ivc_hook_ref_batch")


class TargetError(RuntimeError):
    """The target build, the emulator or its run failed (names the tool or the fault)."""


@dataclass
class M4Image:
    elf: Path
    numeric: str
    symbols: dict[str, tuple[int, int]]        # name -> (address, size)
    sections: dict[str, tuple[int, int]]       # name -> (address, size)

    @property
    def text_bytes(self) -> int:
        return self.sections.get(".text", (0, 0))[1] + self.sections.get(".ARM.exidx", (0, 0))[1]

    @property
    def rodata_bytes(self) -> int:
        return self.sections.get(".rodata", (0, 0))[1]

    @property
    def ram_bytes(self) -> int:
        return self.sections.get(".data", (0, 0))[1] + self.sections.get(".bss", (0, 0))[1]


def build_image(cdir: Path, numeric: str, sources: tuple[str, ...], out_dir: Path) -> M4Image:
    """Link the controller of ``cdir`` (its firmware ``sources`` plus the verification hooks) with
    the harness into ``out_dir/ivc_m4.elf``. The image is cached under the hash of everything the
    link reads (command, sources, headers of ``cdir``, compiler version): the exact law's 3,800-op
    function takes arm-none-eabi-gcc half a minute at -O2, and verify, generate's budget and the
    tests link the same controller more than once."""
    gcc = arm_tool("arm-none-eabi-gcc")
    flags = CORTEX_M4_FLAGS if numeric == "q31" else FLOAT32_FLAGS
    tgt = firmware_dir("target")
    srcs = [str(tgt / "ivc_m4_harness.c"), *(str(cdir / s) for s in sources),
            str(cdir / "ivc_hooks.c"), str(cdir / "ivc_hooks_law.c")]
    keep = ",".join(f"--undefined={s}" for s in ENTRY_POINTS)
    opts = [*flags, "-ffunction-sections", "-fdata-sections", "-nostartfiles", "--specs=nano.specs",
            "--specs=nosys.specs", f"-Wl,--gc-sections,{keep}", "-T", str(tgt / "ivc_m4.ld")]
    inputs = [Path(p) for p in srcs] + [tgt / "ivc_m4.ld"] + sorted(cdir.glob("*.h")) + sorted(tgt.glob("*.h"))
    key = content_key([*opts, compiler_version(gcc), *(f"{p.name}\0{p.read_text()}" for p in inputs)])

    def link(tmp: Path) -> None:
        res = subprocess.run([gcc, *opts, f"-I{cdir}", *srcs, "-lm", "-o", str(tmp)], capture_output=True, text=True)
        if res.returncode != 0:
            raise TargetError(f"arm-none-eabi-gcc could not link the Cortex-M4 image ({numeric}):\n{res.stderr[-4000:]}")

    elf = out_dir / "ivc_m4.elf"
    shutil.copyfile(cached_file(cache_dir() / "m4" / f"ivc_m4_{numeric}_{key}.elf", link), elf)
    return _read_elf(elf, numeric)


def _read_elf(elf: Path, numeric: str) -> M4Image:
    from elftools.elf.elffile import ELFFile
    from elftools.elf.sections import SymbolTableSection
    with open(elf, "rb") as fh:
        ef = ELFFile(fh)
        sections = {s.name: (s["sh_addr"], s["sh_size"]) for s in ef.iter_sections() if s["sh_flags"] & 2}
        symbols = {}
        for s in ef.iter_sections():
            if isinstance(s, SymbolTableSection):
                for sym in s.iter_symbols():
                    if sym.name and sym["st_info"]["type"] in ("STT_FUNC", "STT_OBJECT", "STT_NOTYPE"):
                        symbols[sym.name] = (sym["st_value"], sym["st_size"])
    missing = [s for s in ENTRY_POINTS if s not in symbols]
    if missing:
        raise TargetError(f"{elf}: entry points missing from the image: {', '.join(missing)}")
    return M4Image(elf, numeric, symbols, sections)


# ------------------------------------------------------------------ cycle model
_BRANCH = re.compile(r"^(b|bl|blx|bx|cbz|cbnz|tbb|tbh)(eq|ne|cs|hs|cc|lo|mi|pl|vs|vc|hi|ls|ge|lt|gt|le|al)?(\.w|\.n)?$")
_LOAD_STORE = re.compile(r"^(ldr|str)(b|h|sb|sh|d|ex|exb|exh|t|bt|ht|sbt|sht)?(\.w|\.n)?$")
_MULTI = re.compile(r"^(ldm|stm|push|pop)(ia|db|fd|ea)?(\.w|\.n)?$")
_VMULTI = re.compile(r"^(vldm|vstm|vpush|vpop)(ia|db)?(\.\w+)?$")
_VSLOW = re.compile(r"^(vdiv|vsqrt)(\.f32)?$")
_VMAC = re.compile(r"^(vmla|vmls|vfma|vfms|vnmla|vnmls)(\.f32)?$")


def _register_count(op_str: str) -> int:
    """N of a register list: "{r4, r5, lr}", "r0, {r1, r2}", "{s16, s17}" or a range "{d8-d11}"."""
    inside = op_str.split("{", 1)[1] if "{" in op_str else op_str
    if "-" in inside:
        a, b = re.findall(r"[rsd](\d+)", inside)[:2]
        return int(b) - int(a) + 1
    return inside.count(",") + 1


def instruction_cycles(mnemonic: str, op_str: str) -> tuple[int, bool]:
    """(cycles when the instruction does not branch, whether it can change the PC) of one Thumb-2
    instruction, by the module's cycle table."""
    m = mnemonic.lower()
    for suffix in ("eq", "ne", "cs", "hs", "cc", "lo", "mi", "pl", "vs", "vc", "hi", "ls", "ge", "lt", "gt", "le"):
        # conditional forms inside an IT block (addeq, ...): the same cost
        if m.endswith(suffix) and len(m) > len(suffix) + 1 and not _BRANCH.match(m):
            base = m[: -len(suffix)]
            if base in ("add", "sub", "mov", "ldr", "str", "and", "orr", "eor", "rsb", "cmp", "mvn", "lsl", "lsr", "asr"):
                m = base
    if _BRANCH.match(m):
        return 1, True
    if m.startswith(("sdiv", "udiv")):
        return 12, False
    mm = _MULTI.match(m)
    if mm:
        return 1 + _register_count(op_str), mm.group(1) in ("ldm", "pop") and "pc" in op_str
    if _VMULTI.match(m):
        return 1 + _register_count(op_str), False
    if _VSLOW.match(m):
        return 14, False
    if _VMAC.match(m):
        return 3, False
    if m.startswith(("vldr", "vstr")):
        return 2, False
    if _LOAD_STORE.match(m):
        return 2, ("pc" in op_str.split(",")[0]) if m.startswith("ldr") else False
    if m.startswith(("mov", "add")) and op_str.startswith("pc"):
        return 1, True
    return 1, False


@dataclass
class _Block:
    n_instructions: int
    cycles: int              # every instruction, the closing one not branching
    branch_penalty: int      # extra cycles when control leaves other than by fall-through (P, 0 if none)
    end: int                 # fall-through address


@dataclass
class CallCount:
    instructions: int
    cycles: int
    by_function: dict[str, int]


class M4Emulator:
    """An image in Unicorn's Cortex-M4, with counting calls."""

    def __init__(self, image: M4Image):
        try:
            import capstone
            import unicorn
            from unicorn import arm_const
        except ImportError as e:
            raise TargetError(f"the Cortex-M4 emulator needs unicorn, capstone and pyelftools ({e}): "
                              "pip install unicorn capstone pyelftools (the test extra installs them)") from None
        self._uc_mod, self._arm = unicorn, arm_const
        self.image = image
        mu = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        mu.ctl_set_cpu_model(arm_const.UC_CPU_ARM_CORTEX_M4)
        mu.mem_map(FLASH, FLASH_SIZE)
        mu.mem_map(RAM, RAM_SIZE)
        mu.mem_map(IO, IO_SIZE)
        self.mu = mu
        self.cs = capstone.Cs(capstone.CS_ARCH_ARM, capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
        self._blocks: dict[int, _Block] = {}
        self._funcs = sorted((a & ~1, a + s, n) for n, (a, s) in image.symbols.items() if s > 0)
        self._count: dict[int, int] = {}
        self._taken: dict[int, int] = {}
        self._prev: int | None = None
        mu.hook_add(unicorn.UC_HOOK_BLOCK, self._on_block)
        mu.mem_write(RAM, bytes([STACK_FILL]) * RAM_SIZE)     # the stack's high-water mark reads this back
        self._load()        # then the image: .data and .bss over the fill
        self.stack_top = image.symbols["ivc_m4_stack_top"][0] if "ivc_m4_stack_top" in image.symbols else RAM + RAM_SIZE
        if image.numeric == "float32":
            self._enable_fpu()

    def _load(self) -> None:
        from elftools.elf.elffile import ELFFile
        with open(self.image.elf, "rb") as fh:
            ef = ELFFile(fh)
            for s in ef.iter_sections():
                if not s["sh_flags"] & 2 or s["sh_size"] == 0:
                    continue
                data = s.data() if s["sh_type"] != "SHT_NOBITS" else bytes(s["sh_size"])
                self.mu.mem_write(s["sh_addr"], data)

    def _enable_fpu(self) -> None:
        # CPACR lives in the SCS, which Unicorn's M-profile model keeps as a register
        arm = self._arm
        cpacr = getattr(arm, "UC_ARM_REG_CPACR", None) or getattr(arm, "UC_ARM_REG_C1_C0_2", None)
        try:
            self.mu.reg_write(cpacr, self.mu.reg_read(cpacr) | (0xF << 20))
        except Exception:  # noqa: BLE001 - fall back to the harness's own write
            self.call("ivc_m4_fpu_on")

    # -- counting --------------------------------------------------------------------------------
    def _on_block(self, uc, address: int, size: int, _user) -> None:
        if self._prev is not None:
            pb = self._blocks[self._prev]
            if address != pb.end and pb.branch_penalty:
                self._taken[self._prev] = self._taken.get(self._prev, 0) + 1
        if address not in self._blocks:
            self._blocks[address] = self._decode(address, size)
        self._count[address] = self._count.get(address, 0) + 1
        self._prev = address

    def _decode(self, address: int, size: int) -> _Block:
        code = bytes(self.mu.mem_read(address, size))
        n = cyc = 0
        last_branch = False
        for ins in self.cs.disasm(code, address):
            c, last_branch = instruction_cycles(ins.mnemonic, ins.op_str)
            n += 1
            cyc += c
        return _Block(n, cyc, P_REFILL if last_branch else 0, address + size)

    def call(self, name: str, *args: int, max_instructions: int = 50_000_000) -> tuple[int, CallCount]:
        """Call function ``name`` with integer arguments (r0-r3); its r0 and what it executed."""
        arm = self._arm
        if name not in self.image.symbols:
            raise TargetError(f"{self.image.elf}: no function {name}")
        addr = self.image.symbols[name][0]
        regs = (arm.UC_ARM_REG_R0, arm.UC_ARM_REG_R1, arm.UC_ARM_REG_R2, arm.UC_ARM_REG_R3)
        for r, v in zip(regs, args):
            self.mu.reg_write(r, v & 0xFFFFFFFF)
        self.mu.reg_write(arm.UC_ARM_REG_SP, self.stack_top)
        self.mu.reg_write(arm.UC_ARM_REG_LR, RETURN | 1)
        self._count.clear()
        self._taken.clear()
        self._prev = None
        try:
            self.mu.emu_start(addr | 1, RETURN, count=max_instructions)
        except self._uc_mod.UcError as e:
            pc = self.mu.reg_read(arm.UC_ARM_REG_PC)
            raise TargetError(f"Cortex-M4 emulator: {e} at pc 0x{pc:08x} ({self._function_at(pc)}) in {name}") from None
        pc = self.mu.reg_read(arm.UC_ARM_REG_PC)
        if pc & ~1 != RETURN:
            raise TargetError(f"Cortex-M4 emulator: {name} did not return within {max_instructions} instructions")
        if self._prev is not None and self._blocks[self._prev].branch_penalty:
            self._taken[self._prev] = self._taken.get(self._prev, 0) + 1     # the return itself
        return self.mu.reg_read(arm.UC_ARM_REG_R0), self._tally()

    def _tally(self) -> CallCount:
        ins = cyc = 0
        by: dict[str, int] = {}
        for a, k in self._count.items():
            b = self._blocks[a]
            ins += k * b.n_instructions
            cyc += k * b.cycles + self._taken.get(a, 0) * b.branch_penalty
            f = self._function_at(a)
            by[f] = by.get(f, 0) + k * b.n_instructions
        return CallCount(ins, cyc, dict(sorted(by.items(), key=lambda kv: -kv[1])))

    def _function_at(self, addr: int) -> str:
        for lo, hi, n in self._funcs:
            if lo <= addr < hi:
                return n
        return f"0x{addr:08x}"

    def stack_bytes(self) -> int:
        """Deepest stack use since construction: bytes below the top no longer holding the fill."""
        lo = self.stack_top - 16 * 1024
        mem = bytes(self.mu.mem_read(lo, self.stack_top - lo))
        i = 0
        while i < len(mem) and mem[i] == STACK_FILL:
            i += 1
        return len(mem) - i

    # -- memory helpers ---------------------------------------------------------------------------
    def write(self, symbol: str, data: bytes, offset: int = 0) -> None:
        self.mu.mem_write(self.image.symbols[symbol][0] + offset, data)

    def read(self, symbol: str, size: int | None = None) -> bytes:
        a, s = self.image.symbols[symbol]
        return bytes(self.mu.mem_read(a, size if size is not None else s))

    def io_write(self, offset: int, arr: np.ndarray) -> int:
        b = np.ascontiguousarray(arr).tobytes()
        self.mu.mem_write(IO + offset, b)
        return IO + offset

    def io_read(self, offset: int, dtype, count: int) -> np.ndarray:
        n = np.dtype(dtype).itemsize * count
        return np.frombuffer(bytes(self.mu.mem_read(IO + offset, n)), dtype=dtype).copy()


def check_image_free_of_float(image: M4Image) -> None:
    """A q31 image must not contain soft-float helpers or libm (the symbol check of cbuild)."""
    from codegen.common.cbuild import float_symbols
    bad = sorted(float_symbols(list(image.symbols)))
    if bad:
        raise BuildError(f"q31 Cortex-M4 image links floating point: {', '.join(bad[:12])}")
