"""Where the original's forward pass spends its time, stage by stage, for
`torch_bench.py --stages`. The stages are the ones `mcstereo bench --stages`
reports: fnet, cnet (with the context_zqr_convs), volume (the correlation
volume and its pyramid), lookup (every multi-peak lookup), update_block_0/1/2,
upsample, and other (the rest: normalisation, softmax and top-k, refinement).

Each stage's functions are wrapped with timers; on the CPU PyTorch runs
synchronously, so a stage's wall time is its cost. On CUDA every timer
synchronises first, which serialises the pass a little."""
import contextlib
import statistics
import time

import torch


class Clock:
    """Seconds per stage of one forward pass; nested stages count once."""

    def __init__(self, sync):
        self.sync, self.seconds, self.depth = sync, {}, 0

    @contextlib.contextmanager
    def stage(self, name):
        if self.depth:
            yield
            return
        self.depth += 1
        self.sync()
        start = time.perf_counter()
        try:
            yield
        finally:
            self.sync()
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start
            self.depth -= 1


def timed(clock, name, fn):
    def wrapper(*args, **kwargs):
        with clock.stage(name):
            return fn(*args, **kwargs)

    return wrapper


@contextlib.contextmanager
def instrumented(model, clock):
    """Wraps the stages of `model` (the original MCStereo) with `clock`."""
    import core.mc_stereo as mc

    corr_block = mc.CorrBlock1D_Cost_Volume
    saved = [(mc, "build_correlation_volume"), (corr_block, "__init__"), (corr_block, "__call__")]
    saved = [(owner, attr, getattr(owner, attr)) for owner, attr in saved]
    mc.build_correlation_volume = timed(clock, "volume", mc.build_correlation_volume)
    corr_block.__init__ = timed(clock, "volume", corr_block.__init__)
    corr_block.__call__ = timed(clock, "lookup", corr_block.__call__)
    modules = {"fnet": model.fnet, "cnet": model.cnet, "context_zqr_convs": model.context_zqr_convs,
               "update_block_0": model.update_block_0, "update_block_1": model.update_block_1,
               "update_block_2": model.update_block_2}
    for name, m in modules.items():
        if name == "context_zqr_convs":
            for conv in m:
                conv.forward = timed(clock, "cnet", conv.forward)
        else:
            m.forward = timed(clock, name, m.forward)
    model.upsample_disp = timed(clock, "upsample", model.upsample_disp)
    try:
        yield
    finally:
        for owner, attr, value in saved:
            setattr(owner, attr, value)
        for name, m in modules.items():
            if name == "context_zqr_convs":
                for conv in m:
                    del conv.forward
            else:
                del m.forward
        del model.upsample_disp


def profile(model, left, right, iters, repeats, device="cpu"):
    """Median seconds per stage over `repeats` passes after one warm-up, and
    the median total; each stage also as a share of that total."""
    sync = torch.cuda.synchronize if str(device).startswith("cuda") else (lambda: None)
    runs = []
    with torch.no_grad():
        model(left, right, iters=iters, test_mode=True)
        for _ in range(repeats):
            clock = Clock(sync)
            with instrumented(model, clock):
                sync()
                start = time.perf_counter()
                model(left, right, iters=iters, test_mode=True)
                sync()
                total = time.perf_counter() - start
            clock.seconds["other"] = total - sum(clock.seconds.values())
            clock.seconds["total"] = total
            runs.append(clock.seconds)
    names = runs[0].keys()
    medians = {n: statistics.median(r.get(n, 0.0) for r in runs) for n in names}
    return {n: {"s": s, "share": s / medians["total"]} for n, s in medians.items()}
