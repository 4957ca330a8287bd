"""A tiny numpy rasteriser for rgb_array frames (no pygame or matplotlib needed)."""

from __future__ import annotations

import numpy as np


class Canvas:
    """An RGB frame with world coordinates: ``scale`` pixels per unit, ``origin`` at the centre."""

    def __init__(self, size: int = 400, extent: float = 2.5, centre: tuple[float, float] = (0.0, 0.0)) -> None:
        self.size = size
        self.scale = size / (2.0 * extent)
        self.centre = np.asarray(centre, float)
        self.image = np.full((size, size, 3), 255, dtype=np.uint8)
        jj, ii = np.meshgrid(np.arange(size) + 0.5, np.arange(size) + 0.5)
        # world coordinates of every pixel centre (y up)
        self._px = (jj - size / 2) / self.scale + self.centre[0]
        self._py = (size / 2 - ii) / self.scale + self.centre[1]

    def _paint(self, mask: np.ndarray, color: tuple[int, int, int]) -> None:
        self.image[mask] = color

    def line(self, p0, p1, width: float, color: tuple[int, int, int]) -> None:
        """A thick segment (capsule) of ``width`` world units between world points p0 and p1."""
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        d = p1 - p0
        L2 = float(d @ d) or 1e-12
        s = np.clip(((self._px - p0[0]) * d[0] + (self._py - p0[1]) * d[1]) / L2, 0.0, 1.0)
        dist2 = (self._px - p0[0] - s * d[0]) ** 2 + (self._py - p0[1] - s * d[1]) ** 2
        self._paint(dist2 <= (0.5 * width) ** 2, color)

    def circle(self, c, radius: float, color: tuple[int, int, int]) -> None:
        self._paint((self._px - c[0]) ** 2 + (self._py - c[1]) ** 2 <= radius**2, color)


class HumanWindow:
    """A pygame window showing rgb frames (pygame is the optional ``render`` extra)."""

    def __init__(self, size: int, fps: float) -> None:
        try:
            import pygame
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise ImportError('render_mode="human" needs pygame: pip install "nmpc_gym[render]"') from exc
        self._pg = pygame
        pygame.init()
        self._screen = pygame.display.set_mode((size, size))
        self._clock = pygame.time.Clock()
        self._fps = fps

    def show(self, frame: np.ndarray) -> None:
        pg = self._pg
        pg.event.pump()
        surf = pg.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._screen.blit(surf, (0, 0))
        pg.display.flip()
        self._clock.tick(self._fps)

    def close(self) -> None:
        self._pg.display.quit()
        self._pg.quit()
