# @package env.terrain
kind: flat
roughness: 0
