"""Find import circles between NVMP's modules: `python scripts/import_cycles.py [--runtime-only]`.

Builds the import graph of the nvmp package with grimp (installed with import-linter; every
import counts: top-level, inside functions, and under `if TYPE_CHECKING:` unless --runtime-only)
and prints each strongly connected component of more than one module, i.e. each set of modules
that import one another round a circle, with one circle through it. Exit status 1 if any.
tests/test_architecture.py runs it.
"""

from __future__ import annotations

import sys

import grimp


def import_circles(package: str = "nvmp", type_checking: bool = True) -> list[list[str]]:
    """The strongly connected components (> 1 module) of the package's import graph, sorted."""
    graph = grimp.build_graph(package, exclude_type_checking_imports=not type_checking)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(start: str) -> None:  # Tarjan's algorithm, iterative (no recursion limit)
        work = [(start, iter(sorted(graph.find_modules_directly_imported_by(start))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            module, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
                    break
                if child in on_stack:
                    low[module] = min(low[module], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[module])
                if low[module] == index[module]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == module:
                            break
                    if len(component) > 1:
                        components.append(sorted(component))

    for module in sorted(graph.modules):
        if module not in index:
            visit(module)
    return sorted(components)


def main(argv: list[str]) -> int:
    circles = import_circles(type_checking="--runtime-only" not in argv)
    for component in circles:
        print("import circle:", " <-> ".join(component))
    print(f"{len(circles)} import circle(s) in nvmp")
    return 1 if circles else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
