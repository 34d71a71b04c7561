"""
The live view: a Foxglove WebSocket server beside the running loop.

``ros2 run dualjoint_ros live_view`` runs it.

``schemas`` (ros2msg schema texts from the installed .msg files) and ``scene`` (the joint
drawn from its geometry, angle and health) are pure Python; ``scene_messages`` turns a scene
into foxglove SceneUpdate messages; ``node`` is the rclpy node that runs the server.
"""
