"""symbol_predictor.offline.malloc: freed training-size blocks are reused instead of faulted in
again."""
import subprocess
import sys

import pytest

# A few training steps of the paper's seq2seq model at its training batch (256 windows of SL
# 20), in a child forked from the main thread or from another thread (as multiprocessing.Pool
# forks its replacement workers); prints the child's minor page faults.
PROBE = """
import os, resource, sys, threading
import torch
if sys.argv[1] == "on":
    from symbol_predictor.offline.malloc import keep_freed_memory
    assert keep_freed_memory()
from symbol_predictor.models import build


def steps():
    torch.manual_seed(0)
    torch.set_num_threads(1)
    m = build("seq2seq", window=20)
    opt = torch.optim.AdamW(m.parameters(), lr=1e-3)
    x, s = torch.randn(256, 20, 16), torch.randint(0, 12, (256, 20))
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(16):
        opt.zero_grad()
        m(x, s).logsumexp(-1).mean().backward()
        opt.step()
    print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0, flush=True)


def fork_and_run():
    _ = [bytearray(1000) for _ in range(100)]       # this thread takes its malloc arena
    pid = os.fork()
    if pid == 0:
        steps()
        os._exit(0)
    os.waitpid(pid, 0)


if sys.argv[2] == "main":
    fork_and_run()
else:
    t = threading.Thread(target=fork_and_run)
    t.start()
    t.join()
"""


def faults(mode: str, where: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode, where], capture_output=True,
                         text=True, timeout=300, check=True)
    return int(out.stdout.split()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
@pytest.mark.parametrize("where", ["main", "thread"])
def test_training_steps_reuse_freed_blocks_instead_of_faulting_them_in(where):
    off, on = faults("off", where), faults("on", where)
    # glibc's defaults map the step's large blocks afresh and trim them back every step (about
    # 30 000 faults a step here); kept, only the first step's heap growth faults. Forked from
    # a thread, the child kept that thread's own arena, which the thresholds alone left
    # faulting (455 k against 56 k from the main thread).
    assert on * 3 < off, (on, off)
