"""RGB-D data: the frame type, dataset loaders for the published layouts, point clouds, synthetic domains."""

from backend.data.dataset import RGBDDataset
from backend.data.formats import detect_format, open_dataset, registered_formats
from backend.data.frame import CameraIntrinsics, RGBDFrame
from backend.data.pointcloud import point_cloud

__all__ = ["CameraIntrinsics", "RGBDFrame", "RGBDDataset", "open_dataset", "detect_format", "registered_formats", "point_cloud"]
