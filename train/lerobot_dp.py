"""LeRobot's Diffusion Policy trained on one of our demonstration stores:
``python -m train.lerobot_dp``.

Example::

    python -m train.collect --env pusht --episodes 200 --frames --out data/pusht-frames
    python -m train.lerobot_dp data/pusht-frames runs/lerobot-dp --steps 32500 --batch-size 256
    MJXROBUST_LEROBOT_DP=runs/lerobot-dp python -m eval.robustness \
        --policy eval.lerobot_dp:make_policy --env pusht --suite pusht-ood --out reports/dp

LeRobot's model, loss, optimizer and schedule, fed from the store's frames
(``lab.lerobot_dp``). Needs ``torch``, ``lerobot`` and ``diffusers``.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import tyro

from lab import cli, lerobot_dp


@dataclasses.dataclass(frozen=True)
class Args:
    """LeRobot's Diffusion Policy on a demo store.

    Attributes:
      store: a demo store collected with ``--frames``.
      out: the directory to write the trained policy to.
      train: the training settings.
    """

    store: tyro.conf.Positional[pathlib.Path]
    out: tyro.conf.Positional[pathlib.Path]
    train: tyro.conf.OmitArgPrefixes[lerobot_dp.DPTrainConfig] = lerobot_dp.DPTrainConfig()


def main() -> None:
    args = tyro.cli(Args)
    with cli.error_tail(ImportError):
        record = lerobot_dp.train(args.store, args.out, args.train)
    print(json.dumps({k: record[k] for k in ("steps", "samples", "samples_per_s", "device")}))


if __name__ == "__main__":
    main()
