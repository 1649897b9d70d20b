# @package env.terrain
kind: heightfield
roughness: 1
