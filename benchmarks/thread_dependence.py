"""Which operations of a method's training step give other bytes at another thread count.

`python benchmarks/thread_dependence.py METHOD --root TOY_ROOT [--threads 1 3]` pins the
numerics as `harness` does, then runs one training step of METHOD's toy recipe on the first
two training scans with every ATen operation (forward and backward) run three times: on
copies of its inputs at each of `--threads`, then for real at the portable mode's count. An
operation whose output differs from a copy's, its inputs being the same bytes, splits its
arithmetic by thread count: one line per operation, input shapes and strides, and the
thread count it differed at. Operations that draw random numbers run once (a second draw
would differ anyway). docs/performance.md ("Thread counts") has what it found.
"""

from __future__ import annotations

import argparse
from collections import Counter

from training_step import training_batch

from harness import numerics


def _equal(a, b) -> bool:
    import torch
    from torch.utils._pytree import tree_flatten

    for x, y in zip(tree_flatten(a)[0], tree_flatten(b)[0], strict=True):
        if isinstance(x, torch.Tensor) and x.is_floating_point():
            if x.shape != y.shape or not torch.equal(torch.nan_to_num(x), torch.nan_to_num(y)):
                return False
    return True


def _scanner(threads: tuple[int, ...], found: Counter):
    """A dispatch mode that runs each operation at every count of `threads` on copies first."""
    import torch
    from torch.utils._python_dispatch import TorchDispatchMode
    from torch.utils._pytree import tree_flatten, tree_map

    def copy(x):
        return x.clone() if isinstance(x, torch.Tensor) else x

    class Scan(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if any(word in str(func) for word in ("rand", "dropout", "bernoulli", "normal_",
                                                   "uniform_", "empty", "set_")):  # fmt: skip
                return func(*args, **kwargs)
            trials = {}
            for count in threads:
                torch.set_num_threads(count)
                trials[count] = func(*tree_map(copy, args), **tree_map(copy, kwargs))
            torch.set_num_threads(numerics.PORTABLE_THREADS)
            real = func(*args, **kwargs)
            tensors = [a for a in tree_flatten(args)[0] if isinstance(a, torch.Tensor)]
            for count, out in trials.items():
                if not _equal(real, out):
                    shapes = " ".join(f"{tuple(t.shape)}:{t.stride()}" for t in tensors[:3])
                    found[(str(func), shapes, count)] += 1
            return real

    return Scan()


def scan(method_name: str, root: str, threads: tuple[int, ...]) -> Counter:
    """(operation, its first inputs' shapes and strides, thread count) -> calls that differed."""
    numerics.configure_torch("cpu")
    pipeline, model, batch = training_batch(method_name, "toy", root, 2)
    found: Counter = Counter()
    with _scanner(threads, found):
        pipeline.loss(pipeline.forward(model, batch), batch).backward()
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("method", help="a method the harness trains (frnet, cenet, 3pnet, ...)")
    parser.add_argument(
        "--root", required=True, help="the toy data (`harness data make-toy --out DIR`)"
    )
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 3],
                        help="thread counts compared with the portable mode's (default: 1 3)")  # fmt: skip
    args = parser.parse_args()
    found = scan(args.method, args.root, tuple(args.threads))
    for (op, shapes, count), calls in sorted(found.items()):
        print(f"{op} at {count} threads, {calls} call(s): {shapes}")
    print(f"{len(found)} operation(s) differ" if found else "no operation differs")


if __name__ == "__main__":
    numerics.pin_environment()  # before torch and numba load, as the harness command does
    main()
