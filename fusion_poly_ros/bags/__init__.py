"""nuScenes <-> MCAP bags: conversion, replay through the node's buffer and the core, devkit evaluation, ablation."""
