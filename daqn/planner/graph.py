"""Export the planner's abstract graph to networkx and draw it to a PNG (dashboards).

Nodes are discovered abstract states; edges are abstract transitions observed at the end of
option runs (explore runs included), annotated with the option(s) that lead there, their
global tries and success rates.

Example:
    >>> g = to_networkx(planner, describe=lambda a: f"room {a[0]}")
    >>> draw_graph(planner, "l1_graph.png")
"""
from __future__ import annotations

import math
import textwrap
from pathlib import Path

import networkx as nx
import numpy as np

from daqn.planner.planner import EXPLORE, RMaxPlanner


def _label(describe, abstract: tuple) -> str:
    return str(describe(abstract)) if describe is not None else ",".join(str(v) for v in abstract)


def to_networkx(planner: RMaxPlanner, describe=None) -> nx.DiGraph:
    """The abstract graph as a ``networkx.DiGraph``.

    Args:
        planner: the L1 planner.
        describe: optional ``abstract tuple -> str`` for node labels (default "a,b,c").

    Node attributes: ``label``, ``abstract``, ``predicates``, ``value`` (R-Max V),
    ``explore_count``. Edge attributes: ``count`` (observed transitions), ``options`` (ids,
    -1 = explore), ``tries``, ``successes``, ``success_rate`` (over all runs of those options;
    NaN when only explore runs led there), ``eval_success_rate`` (recent evaluation runs).
    """
    m = planner.model
    g = nx.DiGraph()
    values = planner.values() if m.num_states else np.zeros(0)
    for s, (attrs, preds) in enumerate(zip(m.state_attrs, m.state_preds)):
        g.add_node(s, label=_label(describe, attrs), abstract=attrs, predicates=preds,
                   value=float(values[s]), explore_count=int(m.explore_count[s]))
    for (s, t), info in m.transitions.items():
        opts = sorted(info["options"])
        # discovered options from s whose goal is t (whether or not they were the ones run)
        aimed = [o for o, goal in zip(*m.option_goals(s)) if goal == t]
        tries = int(sum(m.tries[o] for o in aimed))
        succ = int(sum(m.successes[o] for o in aimed))
        rates = [r for r in (m.success_rate(o) for o in aimed) if r is not None]
        g.add_edge(s, t, count=int(info["count"]), options=opts, aimed_options=aimed, tries=tries,
                   successes=succ, success_rate=(succ / tries) if tries else math.nan,
                   eval_success_rate=float(np.mean(rates)) if rates else math.nan,
                   explore_only=opts == [EXPLORE])
    return g


#: networkx's spring layout needs scipy (not a dependency) from 500 nodes on, and its labels are
#: unreadable long before: bigger graphs are drawn as rings, one per value of the first attribute
#: (the location in every shipped abstraction), without labels.
SPRING_LAYOUT_MAX_NODES = 499
LABELLED_MAX_NODES = 200


def short_labels(labels: dict) -> tuple[dict, str]:
    """Node labels without the ``name=value`` words every node shares, and those shared words.

    Why: a full abstract state of Montezuma's Revenge is 13 words long; on a drawing only what
    tells the states apart is readable (``sector=3 keys_held=1``), the rest goes in the title.
    """
    words = {n: str(label).split() for n, label in labels.items()}
    if len(words) < 2:
        return dict(labels), ""
    common = set.intersection(*(set(w) for w in words.values()))
    first = next(iter(words.values()))
    shared = " ".join(w for w in first if w in common)
    return {n: " ".join(x for x in w if x not in common) or str(labels[n]) for n, w in words.items()}, shared


def graph_layout(g: nx.DiGraph) -> dict:
    """Node positions: a spring layout up to :data:`SPRING_LAYOUT_MAX_NODES`, else rings."""
    if g.number_of_nodes() <= SPRING_LAYOUT_MAX_NODES:
        return nx.spring_layout(g, seed=0)
    rings: dict = {}
    for n in g.nodes:
        rings.setdefault(g.nodes[n]["abstract"][0], []).append(n)
    return nx.shell_layout(g, nlist=[rings[k] for k in sorted(rings)])


def draw_graph(planner: RMaxPlanner, path_png, describe=None, title: str | None = None) -> str:
    """Draw the abstract graph (node colour = value, edge colour = success rate) to a PNG.

    Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = to_networkx(planner, describe)
    fig, ax = plt.subplots(figsize=(10, 8), dpi=100)
    shared = ""  # the label words every state shares, shown once under the title
    if g.number_of_nodes():
        pos = graph_layout(g)
        values = [g.nodes[n]["value"] for n in g.nodes]
        labelled = g.number_of_nodes() <= LABELLED_MAX_NODES
        nx.draw_networkx_nodes(g, pos, ax=ax, node_color=values, cmap="viridis", node_size=300 if labelled else 30)
        if labelled:
            labels, shared = short_labels({n: g.nodes[n]["label"] for n in g.nodes})
            nx.draw_networkx_labels(g, pos, ax=ax, labels=labels, font_size=7)
        rates = [0.0 if math.isnan(d["success_rate"]) else d["success_rate"] for _, _, d in g.edges(data=True)]
        nx.draw_networkx_edges(g, pos, ax=ax, edge_color=rates, edge_cmap=plt.cm.RdYlGn,
                               edge_vmin=0.0, edge_vmax=1.0, arrows=True, width=1.2)
    stats = planner.stats()
    heading = title or f"L1 graph: {stats['l1_states']} states, {stats['l1_options']} options"
    if shared:
        heading += "\n" + "\n".join(textwrap.wrap(f"every state: {shared}", 120))
    ax.set_title(heading, fontsize=9)
    ax.axis("off")
    Path(path_png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(str(path_png), bbox_inches="tight")
    plt.close(fig)
    return str(path_png)
