"""`python -m vantage_bridge`: serve a simulator to the vantage runtime over iceoryx2.

    python -m vantage_bridge --sim standin --prefix vantage --lock-step
    python -m vantage_bridge --sim habitat --scene data/scene_datasets/habitat-test-scenes/skokloster-castle.glb
"""

import argparse
import json
import sys

from .services import BridgeError


def main(argv=None):
    p = argparse.ArgumentParser(prog="vantage_bridge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sim", choices=["standin", "habitat"], default="standin")
    p.add_argument("--scene", help="Habitat: the scene file (.glb)")
    p.add_argument("--prefix", default="vantage", help="service name prefix (as `vantage run --set prefix=…`)")
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--hfov-deg", type=float, default=90.0)
    p.add_argument("--lock-step", action="store_true", help="one frame per action (training, eval, tests)")
    p.add_argument("--rate-hz", type=float, default=10.0, help="real-time frame rate")
    p.add_argument("--no-depth", action="store_true")
    p.add_argument("--seed", type=int, default=0, help="start pose")
    p.add_argument("--max-seconds", type=float)
    p.add_argument("--max-actions", type=int)
    p.add_argument("--watermark", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    try:
        if a.sim == "habitat":
            from .habitat import HabitatSim

            if not a.scene:
                raise BridgeError("--sim habitat needs --scene (a .glb Habitat-Sim can load)")
            sim = HabitatSim(a.scene, a.width, a.height, a.hfov_deg)
        else:
            from .sims import StandInSim

            sim = StandInSim(a.width, a.height, a.hfov_deg)
        from .bridge import Bridge

        bridge = Bridge(sim, prefix=a.prefix, lock_step=a.lock_step,
                        with_depth=not a.no_depth, watermark=a.watermark)
        print(f"vantage_bridge: serving {a.sim} {a.width}x{a.height} on {a.prefix}/camera/frames"
              f" ({'lock-step' if a.lock_step else f'{a.rate_hz} Hz'})", file=sys.stderr, flush=True)
        stats = bridge.run(seed=a.seed, max_seconds=a.max_seconds, rate_hz=a.rate_hz,
                           max_actions=a.max_actions)
        print(json.dumps(stats), flush=True)
        return 0
    except BridgeError as e:
        print(f"vantage_bridge: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
