"""``piloc plugins`` and ``piloc config``: what is installed, and what a config resolves to."""

from __future__ import annotations

import json


def show_plugins(args) -> int:
    from piloc.contract.manager import describe_plugins

    records = describe_plugins()
    if args.json:
        print(json.dumps(records, indent=2))
        return 0
    for record in records:
        print(f"{record['plugin']}  ({record['distribution']} {record['version']})")
        if record["broken"]:
            print(f"  BROKEN: {record['broken']}")
            continue
        print(f"  hooks: {', '.join(record['hooks']) or '-'}")
        for kind, entries in record["provides"].items():
            print(f"  {kind}: {', '.join(entry['name'] for entry in entries)}")
            for entry in entries:
                if entry["description"]:
                    print(f"    {entry['name']}: {entry['description']}")
    return 0


def show_config(args) -> int:
    from piloc.config import load_config, resolve_plugins, to_yaml

    print(to_yaml(resolve_plugins(load_config(args.experiment, args.overrides))), end="")
    return 0


def list_configs(args) -> int:
    from piloc.config import GROUPS, experiment_names, group_choices

    print(f"experiment: {', '.join(experiment_names())}")
    for group in GROUPS:
        print(f"{group}: {', '.join(group_choices(group)) or '-'}")
    return 0


def add_commands(subparsers) -> None:
    plugins = subparsers.add_parser("plugins", help="list installed plugins, their versions and hooks")
    plugins.add_argument("--json", action="store_true", help="machine-readable output")
    plugins.set_defaults(handler=show_plugins)

    config = subparsers.add_parser("config", help="show resolved experiment configs")
    actions = config.add_subparsers(dest="config_command", metavar="ACTION")
    actions.required = True
    show = actions.add_parser("show", help="print the fully resolved config")
    show.add_argument("experiment", nargs="?", default="piloc", help="experiment name or YAML path")
    show.add_argument("overrides", nargs="*", help="group=choice or dotted.key=value")
    show.set_defaults(handler=show_config)
    listing = actions.add_parser("list", help="list experiments and the choices of each group")
    listing.set_defaults(handler=list_configs)
