"""The model: the camera, the rotational warp, one window as a problem, and its event images and contrasts."""
