"""fusion-planner HTTP service: FastAPI glue over ``planner`` (see docs/service.md).

``create_app`` lives in ``service.app``; it is not imported here so that ``service.cli`` can set
OpenCV's environment before anything imports cv2.
"""
