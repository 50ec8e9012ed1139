"""The picture at the top of docs/cities.md: the helsinki_fig12 scenario, seed 1, the auction
planner, the frame after 50 steps (t = 100 s), with OpenStreetMap's attribution.

Usage: python docs/cities_picture.py [OUT]   (default docs/helsinki.png)
"""

import sys

from PIL import Image, ImageDraw

import tracking_env
from baselines.policies import AuctionPlanner
from tracking_env.osm import ATTRIBUTION

SEED, STEPS = 1, 50


def main(out: str) -> None:
    env = tracking_env.parallel_env(scenario="helsinki_fig12", render_mode="rgb_array")
    observations, _ = env.reset(seed=SEED)
    planner = AuctionPlanner(env)
    planner.reset(SEED)
    for _ in range(STEPS):
        observations, *_ = env.step(planner.act(observations))
    image = Image.fromarray(env.render())
    draw = ImageDraw.Draw(image)
    text = f"Map data {ATTRIBUTION}"
    _, _, right, bottom = draw.textbbox((0, 0), text)
    x, y = image.width - right - 8, image.height - bottom - 6
    draw.rectangle((x - 4, y - 3, x + right + 4, y + bottom + 3), fill=(255, 255, 255))
    draw.text((x, y), text, fill=(0, 0, 0))
    image.save(out)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs/helsinki.png")
