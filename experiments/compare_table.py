"""The README's wavjax-against-Mitsuba speed table, from the committed figures/errtime/*/compare.csv.

python experiments/compare_table.py [figures/errtime]
(each compare.csv is written by ``python -m wavjax compare configs/experiments/errtime_<scene>.toml --repeat 3``)
"""

import sys
from pathlib import Path

from wavjax.compare import read_compare_csv, speed_table_markdown
from wavjax.studies.sweep import load_sweep

ROOT = Path(__file__).resolve().parent.parent

if __name__ == "__main__":
    folder = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "figures" / "errtime"
    scenes = {}
    order = ["figure2_point", "figure2_area", "cube_rgb", "closed_room"]  # the README's order, others after
    configs = sorted((ROOT / "configs" / "experiments").glob("errtime_*.toml"), key=lambda p: p.stem[8:])
    configs.sort(key=lambda p: order.index(p.stem[8:]) if p.stem[8:] in order else len(order))
    for cfg in configs:
        _, spec = load_sweep(cfg)
        csv = folder / spec.out_dir.name / "compare.csv"
        if csv.exists():
            scenes[f"{spec.out_dir.name} ({spec.reference})"] = read_compare_csv(csv)
    print(speed_table_markdown(scenes))
