"""The end of a balancing measurement window on the cam events, shared by the balancer
(models.balancer), its window checks (models.data_quality) and the closed loop
(models.closed_loop)."""


def window_end_s(closing_cam_s, previous_cam_s, close_margin: float):
    """End of a measurement window [s]: `close_margin` of a cycle (the last cam-to-cam
    period) past its closing cam event, so that the tick ending the window is included
    (the balancer's ``close_at_s``; BalancerConfig.close_margin)."""
    return closing_cam_s + close_margin * (closing_cam_s - previous_cam_s)
