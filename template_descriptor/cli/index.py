"""``template-descriptor index build|add|info`` and ``template-descriptor query``: search a collection.

Registered by :func:`template_descriptor.cli.build_parser`::

    template-descriptor index build MESH_OR_DIR... --out INDEX [--template NAME ...] [--family ...]
                                    [--workers N | --scheduler local:N | --scheduler tcp://HOST:8786]
                                    [--partial] [--no-clouds] [--classes FILE.cla]
    template-descriptor index add INDEX MESH_OR_DIR... [--workers N | --scheduler ADDRESS]
    template-descriptor index scans INDEX [--workers N]
    template-descriptor index clouds INDEX [--workers N]
    template-descriptor index info INDEX [--json]
    template-descriptor query MESH... --index INDEX [--top 10] [--json] [--render hits.png] [--partial]

Library errors propagate; ``cli.main`` prints them as ``error: ...`` (exit 2),
and nothing is written then.  A build or add in which some models failed
writes the others and exits with status 1, like ``describe``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..errors import TemplateDescriptorError
from ..params import INDEX_DEFAULTS, PARAMS, add_arguments
from ._common import cache_dir, cache_flags, report_failures

__all__ = ["register"]

#: Hits drawn per query by ``query --render`` (at most).
RENDER_HITS = 7


def _cmd_build(args) -> int:
    from ..datasets import collect_mesh_paths
    from ..estimator import TemplateDescriptor
    from ..index import ShapeIndex

    out = Path(args.out)
    if (out / "index.json").exists() and not args.force:
        raise TemplateDescriptorError(f"{out} is an index already; add models with `index add {out} ...`, "
                                      "or give --force to replace it")
    ShapeIndex.check_target(out)
    estimator = TemplateDescriptor.from_args(args, defaults=INDEX_DEFAULTS)  # every value checked before any work
    estimator.template_objects()
    classes = None
    if args.classes:
        from ..datasets import read_cla

        classes = read_cla(args.classes)  # a bad class file is refused before any work
        if len(estimator.families) < 2:
            raise TemplateDescriptorError("--classes fits the weights of the fused families; give two or more "
                                          "with --family")
    paths = collect_mesh_paths(args.inputs)
    if not paths:
        raise TemplateDescriptorError(f"no mesh files found in {' '.join(args.inputs)}")
    from ..search import QueryConfig

    config = QueryConfig() if args.fusion is None else QueryConfig(fusion_adaptive=args.fusion == "adaptive")
    idx = ShapeIndex.build(paths, estimator=estimator, cache_dir=cache_dir(args), search=args.search, config=config,
                           partial=args.partial, clouds=not args.no_clouds)
    if len(idx) == 0:
        report_failures(idx.failures, 0, "indexed")
        raise TemplateDescriptorError("no model could be described; nothing was written")
    if classes is not None:
        print(fit_summary(idx.fit_weights(classes)))
        if idx.config.label_penalty > 0:
            print(f"  rankings move towards the class of their first labelled model ({idx.info()['labelled']} "
                  f"labelled; label penalty {idx.config.label_penalty:g})")
    idx.save(out)
    report_failures(idx.failures, len(idx), f"wrote {out}: indexed", idx.repairs)
    return 1 if idx.failures else 0


def fit_summary(rep: dict) -> str:
    """A few lines on fusion weights fitted on labels (:meth:`ShapeIndex.fit_weights`'s report)."""
    w = ", ".join(f"{f} {v:.2f}" for f, v in rep["weights"].items())
    d = ", ".join(f"{f} {v:.2f}" for f, v in rep["defaults"].items())
    L = [f"fusion weights fitted on {rep['labelled']} labelled models of {rep['classes']} classes: {w} "
         f"(defaults: {d})"]
    fit = rep["fit"]
    L.append(f"  on the labelled models: FT {fit['fitted']['FT']:.1f} (defaults {fit['default']['FT']:.1f}), "
             f"NN {fit['fitted']['NN']:.1f} (defaults {fit['default']['NN']:.1f})")
    cv = rep.get("cv")
    if cv:
        L.append(f"  cross-validated ({cv['folds']} folds): FT {cv['fitted']['FT']:.1f} "
                 f"(defaults {cv['default']['FT']:.1f}), NN {cv['fitted']['NN']:.1f} "
                 f"(defaults {cv['default']['NN']:.1f})")
    else:
        L.append("  not cross-validated: that needs 4 labelled models in every labelled class")
    if "applied" in rep:
        L.append("  the index uses the fitted weights" if rep["applied"] == "fitted" else
                 "  the index keeps the default weights: the fitted ones did not cross-validate clearly above them")
    if rep.get("unknown"):
        L.append(f"  {rep['unknown']} labels name models the index does not hold; they were ignored")
    return "\n".join(L)


def _cmd_add(args) -> int:
    from ..datasets import collect_mesh_paths
    from ..index import ShapeIndex

    idx = ShapeIndex.load(args.index)
    idx.check_templates()
    paths = collect_mesh_paths(args.inputs)
    if not paths:
        raise TemplateDescriptorError(f"no mesh files found in {' '.join(args.inputs)}")
    n0 = len(idx)
    added = idx.add(paths, cache_dir=cache_dir(args), n_jobs=args.n_jobs, scheduler=args.scheduler,
                    verbose=args.verbose)
    if added:
        idx.save(args.index)
    report_failures(idx.failures, len(added), f"{args.index}: {n0} + added", idx.repairs[n0:])
    return 1 if idx.failures else 0


def _cmd_scans(args) -> int:
    from ..index import ShapeIndex

    idx = ShapeIndex.load(args.index)
    idx.add_scans(n_jobs=args.n_jobs, verbose=args.verbose)
    idx.save(args.index)
    print(f"{args.index}: simulated one-sided scans of {len(idx)} models from {idx.scans.shape[1]} directions; "
          "query one-sided scans with `query --partial`", file=sys.stderr)
    return 0


def _cmd_clouds(args) -> int:
    from ..index import ShapeIndex

    idx = ShapeIndex.load(args.index)
    idx.add_clouds(n_jobs=args.n_jobs, verbose=args.verbose)
    idx.save(args.index)
    print(f"{args.index}: point clouds of {len(idx)} models described ({', '.join(idx.cloud_families())}); point-cloud "
          "queries are compared with them", file=sys.stderr)
    return 0


def _cmd_info(args) -> int:
    from ..index import ShapeIndex

    idx = ShapeIndex.load(args.index, allow_other_version=True)
    info = idx.info()
    if args.json:
        print(json.dumps(info, indent=1, sort_keys=True))
        return 0
    ident = info["identity"]
    print(f"{args.index}: {info['n']} models, {info['dim']} values each "
          f"(format {info['format_version']}, template-descriptor {info['package_version']})")
    for k in sorted(ident):
        print(f"  {k}: {ident[k]}")
    print(f"  search: {info['search']} (used now: {info['search_used']})")
    if info.get("fusion_weights"):
        rule = "adaptive" if info["query"].get("fusion_adaptive") else "fixed"
        print(f"  fusion: {rule} weights " + ", ".join(f"{f} {v:.2f}" for f, v in info["fusion_weights"].items())
              + ("; prior " + ", ".join(f"{f} {v:.2f}" for f, v in info["fusion_prior"].items())))
        rem = {f: v for f, v in (info.get("fusion_remeshed") or {}).items() if v > 0}
        if rem:
            print("  remeshed soups: " + ", ".join(f"{f} {100 * v:.0f} %" for f, v in rem.items())
                  + " of the models (the prior discounts these families)")
        if info.get("fusion_fit"):
            print("  " + fit_summary(info["fusion_fit"]).replace("\n", "\n  "))
    if info.get("clouds"):
        print(f"  model clouds: {info['clouds']['points']} points a model ({', '.join(info['clouds']['families'])}), "
              "which point-cloud queries are compared with")
    if info.get("scans"):
        print(f"  one-sided scans: {info['scans']['directions']} directions per model (query --partial)")
    if info.get("labelled"):
        print(f"  labels: {info['labelled']} models labelled; rankings move towards the query's predicted class "
              f"(label penalty {info['label_penalty']:g})")
    print(f"  created: {info['created']}")
    return 0


def _query_identity(args, idx) -> dict | None:
    """The identity of the index's parameters with those given on the query's command line (None: none given)."""
    given = {p.name: getattr(args, p.name) for p in PARAMS
             if p.applies is not None and getattr(args, p.name, None) is not None}
    if not given:
        return None
    return idx.estimator.with_runtime().set_params(**given).identity()


def _npz_queries(path: Path) -> tuple[list[str], object, dict]:
    """Rows of a ``describe`` output file and the parameters recorded in it (its ``params``: the identity)."""
    from ..descriptor_file import load_descriptors

    try:
        z = load_descriptors(path)
        ident = json.loads(z["params"])
        if not isinstance(ident, dict):
            raise ValueError("its params are not a JSON object")
    except Exception as exc:  # noqa: BLE001 - any unreadable file is the user's input error
        raise TemplateDescriptorError(f"{path}: cannot be read as a descriptor file ({exc})") from None
    return [f"{path}:{n}" for n in z["names"]], z["descriptors"], ident


def _cmd_query(args) -> int:
    from ..batch import record_line
    from ..index import ShapeIndex, check_identity
    from ..io import load_model
    from ..mesh import Mesh

    idx = ShapeIndex.load(args.index)
    idx.check_templates()
    if args.search:
        idx.search = args.search
    if args.top < 1:
        raise TemplateDescriptorError(f"--top must be at least 1, got {args.top}")
    if args.views and not args.html:
        raise TemplateDescriptorError("--views draws the views family's images on the --html page; give --html PAGE")
    given = _query_identity(args, idx)
    if given is not None:  # refuse before describing anything
        check_identity(idx.identity, given, "the query's parameters", "leave them out to use the index's")
    labels: list[str] = []
    queries: list = []
    for q in args.queries:
        p = Path(q)
        if p.suffix.lower() == ".npz":
            names, D, ident = _npz_queries(p)
            check_identity(idx.identity, ident, str(p), "describe the meshes with the index's parameters, "
                           "or query with the meshes themselves")
            labels += names
            queries += list(D)
        else:
            labels.append(str(q))
            queries.append(str(q))  # described (and repaired) by the index: unreadable → exit 2, no output
    if args.partial:
        if any(not isinstance(q, str) for q in queries):
            raise TemplateDescriptorError("--partial compares a scan's points with the index's simulated scans; give "
                                          "point clouds or meshes, not descriptor files")
        hits = [idx.query_partial(q, args.top) for q in queries]
        idx.last_query_repairs = [""] * len(queries)
    else:
        hits = idx.query_many(queries, args.top, rerank=args.rerank, repair=args.repair)
    models = [load_model(q) if isinstance(q, str) else None for q in queries] if args.render or args.html else []
    if args.render:  # the picture draws surfaces: a point-cloud query (a vertex-only PLY) has none
        _render(args.render, labels, [m if isinstance(m, Mesh) else None for m in models], hits)
    if args.html:
        _html(args, idx, labels, models, hits)
    for label, hs, record in zip(labels, hits, idx.last_query_repairs):
        if args.json:
            print(json.dumps({"query": label, **({"repair": json.loads(record)} if record else {}),
                              "hits": [h.to_dict() for h in hs]}))
            continue
        reranked = bool(hs) and hs[0].score is not None
        print(f"{label}:" + ("  (distance: fused; score: re-ranking, 1 = highest)" if reranked else ""))
        if record_line(record):
            print(f"       {record_line(record)}")  # which mesh each family of the query saw
        for r, h in enumerate(hs, 1):
            score = f"  score {h.score:.3f}" if h.score is not None else ""
            lacks = _missing_note(h.repair)
            print(f"  {r:>3}. {h.name:<24} distance {h.distance:.6g}{score}  {h.path}{lacks}")
    for out in (args.render, args.html):
        if out:
            print(f"wrote {out}", file=sys.stderr)
    return 0


def _missing_note(record: str) -> str:
    """``  (template missing)`` for a hit whose record has a family missing, else ``""``."""
    from ..repair import RepairReport

    try:
        missing = RepairReport.from_dict(json.loads(record)).missing if record else {}
    except (ValueError, TypeError):
        return ""
    return f"  ({', '.join(missing)} missing)" if missing else ""


def _html(args, idx, labels, meshes, hits) -> None:
    from ..datasets import read_cla
    from ..hits_page import write_hits_page
    from ..io import load_model

    def load(h):
        try:
            return load_model(h.path) if h.path else None
        except TemplateDescriptorError:
            return None

    classes = read_cla(args.classes) if args.classes else None
    write_hits_page(args.html, list(zip(labels, meshes)), hits, load, classes=classes, repairs=idx.repairs,
                    views=args.views)


def _render(out: str, labels, meshes, hits) -> None:
    """One row per query: the query, then its first hits, distances in the titles."""
    from ..io import load_mesh
    from ..mesh import sphere_mesh
    from ..render import render_meshes

    if any(m is None for m in meshes):
        raise TemplateDescriptorError("--render needs mesh queries (a descriptor file has no surface to draw)")
    n_hits = min(RENDER_HITS, max(len(h) for h in hits))
    panels, titles, colors = [], [], []
    for label, M, hs in zip(labels, meshes, hits):
        panels.append(M)
        titles.append(f"query: {Path(label).name}")
        colors.append("#d9a441")
        for r in range(n_hits):
            if r >= len(hs):
                panels.append(sphere_mesh(20, 0.01))
                titles.append("")
            else:
                h = hs[r]
                try:
                    panels.append(load_mesh(h.path))
                    titles.append(f"{r + 1}. {h.name}  d = {h.distance:.3g}")
                except TemplateDescriptorError:
                    panels.append(sphere_mesh(20, 0.01))
                    titles.append(f"{r + 1}. {h.name}  d = {h.distance:.3g} (file missing)")
            colors.append("#9fb4c7")
    render_meshes(panels, titles=titles, colors=colors, n_cols=n_hits + 1, link_views=False, out=out,
                  off_screen=True)


# ------------------------------------------------------------------ parser


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``index`` and ``query`` subcommands to the main parser."""
    ip = subparsers.add_parser("index", help="build, grow and inspect a shape index (search a collection)")
    isub = ip.add_subparsers(dest="index_command", metavar="ACTION")
    ip.set_defaults(func=lambda args: (ip.print_help(sys.stderr), 2)[1])

    def search_flag(p, default, help):
        p.add_argument("--search", choices=("auto", "exact", "faiss"), default=default, help=help)

    def json_flag(p, help):
        p.add_argument("--json", action="store_true", help=help)

    run_time = ("n_jobs", "scheduler", "verbose")
    p = isub.add_parser("build", help="describe meshes or folders of meshes and write an index",
                        description="Describe every mesh (folders are searched recursively) and write an index "
                        "directory (index.json + a data .npz; see template_descriptor.index).")
    p.add_argument("inputs", nargs="+", metavar="MESH_OR_DIR")
    p.add_argument("--out", "-o", required=True, metavar="INDEX", help="index directory to write")
    add_arguments(p, defaults=INDEX_DEFAULTS)
    cache_flags(p)
    search_flag(p, "auto", "each family's search, stored in the index (default auto: FAISS for large indexes when "
                "installed)")
    p.add_argument("--force", action="store_true", help="replace an existing index at --out")
    p.add_argument("--fusion", choices=("fixed", "adaptive"), default=None,
                   help="the families' weights: fixed (retrieval.FAMILY_WEIGHTS times a coherence prior, the best "
                   "measured with the default families) or adaptive (also times each query's separation in each "
                   "family, the better rule measured for template, shape-dna, d2 without views: "
                   "results/fusion_three_families.md); default: search.FUSION_ADAPTIVE (fixed); stored in the index")
    p.add_argument("--classes", metavar="FILE.cla", default=None,
                   help="classes of some of the models (Princeton .cla, model names as the index names them): the "
                   "families' fusion weights are fitted on them, with cross-validated figures (index info shows them), "
                   "and each query's ranking moves towards the class of the first labelled model in it (the index "
                   "keeps the labels)")
    p.add_argument("--partial", action="store_true",
                   help="also simulate one-sided scans of every model (views.SCAN_DIRECTIONS directions; about half "
                   "a second a model), so that `query --partial` matches one-sided scans")
    p.add_argument("--no-clouds", action="store_true",
                   help="do not describe a point cloud of every model's surface (index.CLOUD_POINTS samples; about "
                   "0.1 to 0.2 s a model), which point-cloud queries are compared with: without them a point-cloud "
                   "query is compared with the meshes' blocks, and finds its class less often "
                   "(results/point_queries.md); add them later with `index clouds INDEX`")
    p.set_defaults(func=_cmd_build)

    p = isub.add_parser("clouds", help="describe a point cloud of every model of an index (for point-cloud queries)")
    p.add_argument("index", metavar="INDEX")
    add_arguments(p, only=("n_jobs", "verbose"))
    p.set_defaults(func=_cmd_clouds)

    p = isub.add_parser("scans", help="simulate one-sided scans of every model of an index (for query --partial)")
    p.add_argument("index", metavar="INDEX")
    add_arguments(p, only=("n_jobs", "verbose"))
    p.set_defaults(func=_cmd_scans)

    p = isub.add_parser("add", help="describe more meshes with the index's parameters and add them")
    p.add_argument("index", metavar="INDEX")
    p.add_argument("inputs", nargs="+", metavar="MESH_OR_DIR")
    add_arguments(p, only=run_time)
    cache_flags(p)
    p.set_defaults(func=_cmd_add)

    p = isub.add_parser("info", help="size and descriptor parameters of an index")
    p.add_argument("index", metavar="INDEX")
    json_flag(p, "print the information as JSON")
    p.set_defaults(func=_cmd_info)

    p = subparsers.add_parser("query", help="the models of an index nearest to each query mesh",
                              description="Describe each query mesh with the index's parameters and print its "
                              "nearest models. A .npz from `describe` can stand for its meshes.")
    p.add_argument("queries", nargs="+", metavar="MESH")
    p.add_argument("--index", "-i", required=True, metavar="INDEX")
    p.add_argument("--top", "-k", type=int, default=10, help="hits per query (default: 10)")
    json_flag(p, 'one JSON object per query: {"query": ..., "hits": [{"name", "path", "distance", '
                 '"rerank_score"}, ...]}')
    p.add_argument("--render", metavar="PNG", help=f"write a picture: each query and its first {RENDER_HITS} hits")
    p.add_argument("--html", metavar="HTML", help="write one self-contained page: each query and its hits as 3D "
                   "views to turn, with names, distances, scores, classes (--classes) and repair records")
    p.add_argument("--classes", metavar="CLA", help="a Princeton .cla class file: the page shows each hit's class")
    p.add_argument("--views", action="store_true", help="with --html: under each view, the views family's images "
                   "(front and back depth, silhouette, per principal axis)")
    search_flag(p, None, "override the index's search method")
    p.add_argument("--rerank", action=argparse.BooleanOptionalAction, default=None,
                   help="re-rank by diffusion on the collection's fused k-NN graph (default: as the index says, "
                        "which is yes unless it was built otherwise); hits keep their fused distances and show "
                        "the re-ranking score beside them")
    p.add_argument("--partial", action="store_true",
                   help="the query is a one-sided scan (one depth-camera frame, a scan from one side): compare it "
                   "with each model's simulated one-sided scans (the index needs them: index build --partial, or "
                   "index scans INDEX); the views family alone, no fusion, no re-ranking")
    add_arguments(p, only=("repair",), defaults={"repair": None})  # prepares the query; not part of the identity
    g = p.add_argument_group("descriptor parameters (optional: the index's are used; others are refused)")
    descriptor = [q.name for q in PARAMS if q.applies is not None and q.flags]
    add_arguments(g, only=descriptor, defaults={name: None for name in descriptor})
    p.set_defaults(func=_cmd_query)
