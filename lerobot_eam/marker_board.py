"""The calibration target: a ChArUco board (a chessboard whose white squares hold ArUco markers)
lying flat on the table at a known pose in the robot base frame.

Why ChArUco: its points are the chessboard's inner corners, saddle points that refine to a few
hundredths of a pixel (``cv2.cornerSubPix``), and each corner is named by the markers beside it, so
a board partly hidden by an object or the arm still gives identified corners. A plain checkerboard
must be seen whole to be identified; bare ArUco markers give corners fitted from edges, several
times less accurate.

Layout (the defaults): 8 x 8 squares of 60 mm, a 48 cm board, markers 45 mm from OpenCV's
``DICT_4X4_50``, centred on the default workspace's centre (0.5, 0) m. At ``yaw_deg = 0`` the
printed image's up points along base +x (away from the robot) and its right along base -y, as the
orthographic top view at camera yaw 0 shows it; ``yaw_deg`` turns it counter-clockwise seen from
above. ``python -m lerobot_eam.calibrate --write-board board.png`` writes the printable image.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

DEFAULT_SQUARES = 8
DEFAULT_SQUARE_M = 0.06
MARKER_FRACTION = 0.75  # marker side / square side


@dataclass(frozen=True)
class MarkerBoard:
    """A ChArUco board on the table (see the module docstring).

    Attributes:
        squares: squares along each side (the board is square).
        square_m: side of a chessboard square, metres (measure it on the print).
        dictionary: the OpenCV ArUco dictionary of the markers (``cv2.aruco.DICT_*`` name).
        centre_x_m, centre_y_m: the board's centre, base frame, metres.
        yaw_deg: the board's turn about base +z, degrees (0: printed up = base +x).
        surface_z_m: height of the printed surface above the table top, metres (paper: ~0).
    """

    squares: int = DEFAULT_SQUARES
    square_m: float = DEFAULT_SQUARE_M
    dictionary: str = "DICT_4X4_50"
    centre_x_m: float = 0.5
    centre_y_m: float = 0.0
    yaw_deg: float = 0.0
    surface_z_m: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.squares, int) and 3 <= self.squares <= 20):
            raise ValueError(f"a marker board needs 3-20 squares a side, got {self.squares!r}")
        if not 0.001 <= self.square_m <= 1.0:
            raise ValueError(f"the board's square side must be 1 mm - 1 m, got {self.square_m} m")

    @property
    def side_m(self) -> float:
        return self.squares * self.square_m

    @property
    def num_corners(self) -> int:
        """Inner chessboard corners, the calibration points: ``(squares - 1)**2``."""
        return (self.squares - 1) ** 2

    def to_dict(self) -> dict:
        return asdict(self)

    def cv_board(self):
        """The ``cv2.aruco.CharucoBoard``; a clear error for a dictionary too small for the board."""
        import cv2

        name = self.dictionary
        if not name.startswith("DICT_") or not hasattr(cv2.aruco, name):
            raise ValueError(f"unknown ArUco dictionary {name!r}: use a cv2.aruco.DICT_* name such as DICT_4X4_50")
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
        markers = self.squares * self.squares // 2
        if dictionary.bytesList.shape[0] < markers:
            raise ValueError(f"{name} has {dictionary.bytesList.shape[0]} markers, a {self.squares}x{self.squares} board needs {markers}")
        return cv2.aruco.CharucoBoard((self.squares, self.squares), self.square_m, self.square_m * MARKER_FRACTION, dictionary)

    def corners_m(self, ids=None) -> np.ndarray:
        """Base-frame positions (N, 3) of the chessboard corners ``ids`` (all, in id order, if None)."""
        ids = np.arange(self.num_corners) if ids is None else np.asarray(ids, dtype=int).reshape(-1)
        n = self.squares - 1
        # OpenCV's board frame: corner id = row * n + col, at (col + 1, row + 1) squares from the
        # printed image's top-left corner, x to the image right, y down.
        bx = (ids % n + 1) * self.square_m
        by = (ids // n + 1) * self.square_m
        half = self.side_m / 2
        up, left = half - by, half - bx  # printed up = base +x, printed right = base -y at yaw 0
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        x = self.centre_x_m + c * up - s * left
        y = self.centre_y_m + s * up + c * left
        return np.stack([x, y, np.full_like(x, self.surface_z_m)], axis=-1)

    def image(self, px_per_square: int, margin_px: int = 0) -> np.ndarray:
        """The board as a uint8 grayscale image, ``px_per_square`` pixels a square, with a white
        margin of ``margin_px`` (0 for a texture that is exactly the board)."""
        side = self.squares * px_per_square
        return self.cv_board().generateImage((side + 2 * margin_px, side + 2 * margin_px), marginSize=margin_px, borderBits=1)
