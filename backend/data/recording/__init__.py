"""Robot recordings as datasets: ROS 1 `.bag`, ROS 2 bags (sqlite3 / MCAP), `.mcap`, RealSense Viewer `.bag`.

Read with `rosbags` (no ROS install). `open_recording(path)` (or `backend.data.open_dataset(path)`) gives an
`RGBDDataset` of colour/depth pairs matched by timestamp, depth registered to colour where the recording did
not. CLI: `python -m backend.data.recording inspect <bag>` / `extract <bag> --out datasets/<name> [--every N]`.
"""

from backend.data.recording.config import RecordingConfig
from backend.data.recording.dataset import RecordingDataset, open_recording
from backend.data.recording.pairing import Pair, Pairing, pair_by_time
from backend.data.recording.register import register_depth
from backend.data.recording.source import BagSource, is_bag_path
from backend.data.recording.streams import StreamPlan, plan_streams

__all__ = ["RecordingConfig", "RecordingDataset", "open_recording", "Pair", "Pairing", "pair_by_time",
           "register_depth", "BagSource", "is_bag_path", "StreamPlan", "plan_streams"]
