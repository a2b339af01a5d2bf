rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 204000000
  files:
  - duration:
      nanoseconds: 204000000
    message_count: 6
    path: rosbag2_without_db.db3
    starting_time:
      nanoseconds_since_epoch: 1781510400001000000
  message_count: 6
  relative_file_paths:
  - rosbag2_without_db.db3
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1781510400001000000
  storage_identifier: sqlite3
  topics_with_message_count:
  - message_count: 3
    topic_metadata:
      name: /gps/fix
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/NavSatFix
      type_description_hash: 
        RIHS01_62223ab3fe210a15976021da7afddc9e200dc9ec75231c1b6a557fc598a65404
  - message_count: 3
    topic_metadata:
      name: /points
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/PointCloud2
      type_description_hash: 
        RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5
  version: 9
