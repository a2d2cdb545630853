//! The feature catalog: every visual feature of SPEC §4 (thesis §3.2, §6.1) with a stable
//! snake_case name, its unit, a one-line definition and a fixed index into
//! [`FeatureVector`], a plain `[f64; FEATURE_COUNT]`. Models name the features they read, so
//! names and order only ever grow at the end; a test pins uniqueness and the index rule.
//!
//! Frames and conventions used by every definition: robot frame +x forward, +y left, metres;
//! azimuths and bearings in radians, counter-clockwise from straight ahead, in (−π, π];
//! "max range" is the LUT's `max_range_m` (3 m on the 16 × 20 sonar); "the grid" is the
//! bird's-eye floor grid (0.05 m cells, the disc of max range around the robot, the robot's
//! own body disc counted as floor); "the region" is the 8-connected floor component of the
//! grid that contains the robot. The last 20 entries, `pc_01`…`pc_20`, are the projection of
//! the frame's floor mask onto the behavior set's PCA (`perception::pca`), which the pipeline
//! writes after the features; segmentation lives elsewhere.

use std::fmt::Write as _;

/// Catalog entry of one feature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeatureInfo {
    pub feature: Feature,
    pub name: &'static str,
    pub unit: &'static str,
    pub definition: &'static str,
}

impl FeatureInfo {
    /// Index into [`FeatureVector`].
    pub fn index(&self) -> usize {
        self.feature as usize
    }
}

macro_rules! catalog {
    ($($variant:ident, $name:literal, $unit:literal, $def:literal;)*) => {
        /// One feature; `feature as usize` is its index in [`FeatureVector`].
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(u16)]
        pub enum Feature {
            $($variant,)*
        }

        const ALL: &[Feature] = &[$(Feature::$variant,)*];

        /// Number of features in the catalog.
        pub const FEATURE_COUNT: usize = ALL.len();

        static CATALOG: [FeatureInfo; FEATURE_COUNT] = [
            $(FeatureInfo { feature: Feature::$variant, name: $name, unit: $unit, definition: $def },)*
        ];
    };
}

catalog! {
    SectorDmin00, "sector_00_dmin_m", "m", "visual sonar sector 0 (centre 0 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin01, "sector_01_dmin_m", "m", "visual sonar sector 1 (centre 22.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin02, "sector_02_dmin_m", "m", "visual sonar sector 2 (centre 45 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin03, "sector_03_dmin_m", "m", "visual sonar sector 3 (centre 67.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin04, "sector_04_dmin_m", "m", "visual sonar sector 4 (centre 90 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin05, "sector_05_dmin_m", "m", "visual sonar sector 5 (centre 112.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin06, "sector_06_dmin_m", "m", "visual sonar sector 6 (centre 135 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin07, "sector_07_dmin_m", "m", "visual sonar sector 7 (centre 157.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin08, "sector_08_dmin_m", "m", "visual sonar sector 8 (centre 180 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin09, "sector_09_dmin_m", "m", "visual sonar sector 9 (centre -157.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin10, "sector_10_dmin_m", "m", "visual sonar sector 10 (centre -135 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin11, "sector_11_dmin_m", "m", "visual sonar sector 11 (centre -112.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin12, "sector_12_dmin_m", "m", "visual sonar sector 12 (centre -90 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin13, "sector_13_dmin_m", "m", "visual sonar sector 13 (centre -67.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin14, "sector_14_dmin_m", "m", "visual sonar sector 14 (centre -45 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    SectorDmin15, "sector_15_dmin_m", "m", "visual sonar sector 15 (centre -22.5 deg, 22.5 deg wide, CCW from ahead): range of its first occupied segment, max range if none";
    DminFront, "dmin_front_m", "m", "front half plane [-90, 90] deg: min obstacle range (over 72 front wedges of 2.5 deg), max range if none";
    InvDminFront, "inv_dmin_front_per_m", "1/m", "1 / dmin_front_m";
    ThetaMinFront, "theta_min_front_rad", "rad", "bearing of the nearest front obstacle: non-floor-area-weighted mean azimuth of its first occupied segment (0 if none)";
    Dc, "dc_m", "m", "critical zone [-30, 30] deg: min obstacle range, max range if none";
    InvDc, "inv_dc_per_m", "1/m", "1 / dc_m";
    ThetaC, "theta_c_rad", "rad", "bearing of the nearest obstacle in the critical zone (0 if none)";
    ThetaSafe, "theta_safe_rad", "rad", "free direction in [-90, 90] deg (1 deg steps) closest to the heading whose lane of half-width safe_clearance_m is obstacle-free for safe_lookahead_m (else the lane free the longest)";
    SinThetaSafe, "sin_theta_safe", "1", "sin(theta_safe_rad) (obstacle-avoidance input, thesis 6.1)";
    CosThetaMinOverDmin, "cos_theta_min_over_dmin_per_m", "1/m", "cos(theta_min_front_rad) / dmin_front_m (obstacle-avoidance input, thesis 6.1)";
    TurnFlag, "turn_flag", "1", "previous turn direction from the controller: -1 left, 0 none, +1 right";
    Part2_0Dmin, "part2_0_dmin_m", "m", "front partition 1 of 2 (azimuth [-90, 0) deg): min obstacle range, max range if none";
    Part2_0Theta, "part2_0_theta_min_rad", "rad", "front partition 1 of 2: bearing of that nearest obstacle (partition centre if none)";
    Part2_1Dmin, "part2_1_dmin_m", "m", "front partition 2 of 2 (azimuth [0, 90) deg): min obstacle range, max range if none";
    Part2_1Theta, "part2_1_theta_min_rad", "rad", "front partition 2 of 2: bearing of that nearest obstacle (partition centre if none)";
    Part4_0Dmin, "part4_0_dmin_m", "m", "front partition 1 of 4 (azimuth [-90, -45) deg): min obstacle range, max range if none";
    Part4_0Theta, "part4_0_theta_min_rad", "rad", "front partition 1 of 4: bearing of that nearest obstacle (partition centre if none)";
    Part4_1Dmin, "part4_1_dmin_m", "m", "front partition 2 of 4 (azimuth [-45, 0) deg): min obstacle range, max range if none";
    Part4_1Theta, "part4_1_theta_min_rad", "rad", "front partition 2 of 4: bearing of that nearest obstacle (partition centre if none)";
    Part4_2Dmin, "part4_2_dmin_m", "m", "front partition 3 of 4 (azimuth [0, 45) deg): min obstacle range, max range if none";
    Part4_2Theta, "part4_2_theta_min_rad", "rad", "front partition 3 of 4: bearing of that nearest obstacle (partition centre if none)";
    Part4_3Dmin, "part4_3_dmin_m", "m", "front partition 4 of 4 (azimuth [45, 90) deg): min obstacle range, max range if none";
    Part4_3Theta, "part4_3_theta_min_rad", "rad", "front partition 4 of 4: bearing of that nearest obstacle (partition centre if none)";
    Part8_0Dmin, "part8_0_dmin_m", "m", "front partition 1 of 8 (azimuth [-90, -67.5) deg): min obstacle range, max range if none";
    Part8_0Theta, "part8_0_theta_min_rad", "rad", "front partition 1 of 8: bearing of that nearest obstacle (partition centre if none)";
    Part8_1Dmin, "part8_1_dmin_m", "m", "front partition 2 of 8 (azimuth [-67.5, -45) deg): min obstacle range, max range if none";
    Part8_1Theta, "part8_1_theta_min_rad", "rad", "front partition 2 of 8: bearing of that nearest obstacle (partition centre if none)";
    Part8_2Dmin, "part8_2_dmin_m", "m", "front partition 3 of 8 (azimuth [-45, -22.5) deg): min obstacle range, max range if none";
    Part8_2Theta, "part8_2_theta_min_rad", "rad", "front partition 3 of 8: bearing of that nearest obstacle (partition centre if none)";
    Part8_3Dmin, "part8_3_dmin_m", "m", "front partition 4 of 8 (azimuth [-22.5, 0) deg): min obstacle range, max range if none";
    Part8_3Theta, "part8_3_theta_min_rad", "rad", "front partition 4 of 8: bearing of that nearest obstacle (partition centre if none)";
    Part8_4Dmin, "part8_4_dmin_m", "m", "front partition 5 of 8 (azimuth [0, 22.5) deg): min obstacle range, max range if none";
    Part8_4Theta, "part8_4_theta_min_rad", "rad", "front partition 5 of 8: bearing of that nearest obstacle (partition centre if none)";
    Part8_5Dmin, "part8_5_dmin_m", "m", "front partition 6 of 8 (azimuth [22.5, 45) deg): min obstacle range, max range if none";
    Part8_5Theta, "part8_5_theta_min_rad", "rad", "front partition 6 of 8: bearing of that nearest obstacle (partition centre if none)";
    Part8_6Dmin, "part8_6_dmin_m", "m", "front partition 7 of 8 (azimuth [45, 67.5) deg): min obstacle range, max range if none";
    Part8_6Theta, "part8_6_theta_min_rad", "rad", "front partition 7 of 8: bearing of that nearest obstacle (partition centre if none)";
    Part8_7Dmin, "part8_7_dmin_m", "m", "front partition 8 of 8 (azimuth [67.5, 90) deg): min obstacle range, max range if none";
    Part8_7Theta, "part8_7_theta_min_rad", "rad", "front partition 8 of 8: bearing of that nearest obstacle (partition centre if none)";
    ColHeight1, "col1_height_m", "m", "panoramic column 1 (azimuth [135, 180) deg): mean free range of its 1-deg beams (capped at max range)";
    ColHeight2, "col2_height_m", "m", "panoramic column 2 (azimuth [90, 135) deg): mean free range of its 1-deg beams (capped at max range)";
    ColHeight3, "col3_height_m", "m", "panoramic column 3 (azimuth [45, 90) deg): mean free range of its 1-deg beams (capped at max range)";
    ColHeight4, "col4_height_m", "m", "panoramic column 4 (azimuth [0, 45) deg): mean free range of its 1-deg beams (capped at max range)";
    ColHeight5, "col5_height_m", "m", "panoramic column 5 (azimuth [-45, 0) deg): mean free range of its 1-deg beams (capped at max range)";
    ColHeight6, "col6_height_m", "m", "panoramic column 6 (azimuth [-90, -45) deg): mean free range of its 1-deg beams (capped at max range)";
    ColHeight7, "col7_height_m", "m", "panoramic column 7 (azimuth [-135, -90) deg): mean free range of its 1-deg beams (capped at max range)";
    ColHeight8, "col8_height_m", "m", "panoramic column 8 (azimuth [-180, -135) deg): mean free range of its 1-deg beams (capped at max range)";
    ColFloor1, "col1_floor_m2", "m^2", "panoramic column 1: floor area within max range";
    ColFloor2, "col2_floor_m2", "m^2", "panoramic column 2: floor area within max range";
    ColFloor3, "col3_floor_m2", "m^2", "panoramic column 3: floor area within max range";
    ColFloor4, "col4_floor_m2", "m^2", "panoramic column 4: floor area within max range";
    ColFloor5, "col5_floor_m2", "m^2", "panoramic column 5: floor area within max range";
    ColFloor6, "col6_floor_m2", "m^2", "panoramic column 6: floor area within max range";
    ColFloor7, "col7_floor_m2", "m^2", "panoramic column 7: floor area within max range";
    ColFloor8, "col8_floor_m2", "m^2", "panoramic column 8: floor area within max range";
    ColRatio18, "col_ratio_1_8", "1", "floor area ratio of panoramic columns 1 / 8 ((a+0.01)/(b+0.01), m^2)";
    ColRatio27, "col_ratio_2_7", "1", "floor area ratio of panoramic columns 2 / 7";
    ColRatio36, "col_ratio_3_6", "1", "floor area ratio of panoramic columns 3 / 6";
    ColRatio45, "col_ratio_4_5", "1", "floor area ratio of panoramic columns 4 / 5";
    RightLeftFloorRatio, "right_left_floor_ratio", "1", "floor area right (azimuth < 0, columns 5-8) / left (columns 1-4), +0.01 m^2 each";
    ColLineSlope, "col_line_slope_m", "m", "slope (m per column) of the line through (1, col1_height_m) and (8, col8_height_m)";
    ColLineIntercept, "col_line_intercept_m", "m", "that line's value at column 0";
    FloorArea, "floor_area_m2", "m^2", "floor area within max range (area-weighted floor pixels; body disc excluded)";
    ObstacleArea, "obstacle_area_m2", "m^2", "non-floor area within max range";
    Rfnf, "rfnf", "1", "floor_area_m2 / obstacle_area_m2 (obstacle area floored at 0.01 m^2)";
    Wmax, "wmax_m", "m", "max free width: longest run of floor cells across the heading (constant x) in the front half of the grid (x >= 0)";
    WmaxMidY, "wmax_mid_y_m", "m", "lateral position (robot y, + left) of the midpoint of that run (the image x of the midpoint)";
    WmaxRowX, "wmax_row_x_m", "m", "forward distance (robot x) of that run";
    M00, "m00_m2", "m^2", "moments region (floor pixels within max range, area-weighted, plus the body disc): area";
    CentroidX, "centroid_x_m", "m", "moments region: centroid x";
    CentroidY, "centroid_y_m", "m", "moments region: centroid y";
    Perimeter, "perimeter_m", "m", "length of the region's traced and smoothed boundary";
    Circularity, "circularity", "1", "4 pi m00 / perimeter^2";
    AxisAngle, "axis_angle_rad", "rad", "principal (major) axis angle of the moments region, 0.5 atan2(2 mu11, mu20 - mu02), in (-pi/2, pi/2]";
    SemiMajor, "semi_major_m", "m", "semi-major axis of the ellipse with the same second moments (2 sqrt(lambda1 / m00))";
    SemiMinor, "semi_minor_m", "m", "semi-minor axis of that ellipse";
    AxisRatio, "axis_ratio", "1", "semi_minor_m / semi_major_m (1 for a disc)";
    LookaheadX, "lookahead_x_m", "m", "look-ahead point A = centroid + lookahead_m (2 m) along the major axis, forward-pointing: x";
    LookaheadY, "lookahead_y_m", "m", "look-ahead point A: y";
    LookaheadBearing, "lookahead_bearing_rad", "rad", "bearing of A seen from the robot, atan2(A_y, A_x)";
    Alpha, "alpha_rad", "rad", "lateral offset angle: axis_angle - lookahead bearing = atan(lateral offset of the robot from the major axis / along-axis distance to A); > 0 when the robot is left of the axis, 0 on it";
    Beta, "beta_rad", "rad", "orientation error: robot heading relative to the forward major axis (-axis_angle); > 0 when the robot is turned left of the axis";
    CurvMean, "curv_mean_per_m", "1/m", "boundary curvature (smoothed contour, > 0 convex): mean";
    CurvMedian, "curv_median_per_m", "1/m", "boundary curvature: median";
    CurvVar, "curv_var_per_m2", "1/m^2", "boundary curvature: variance";
    CurvStd, "curv_std_per_m", "1/m", "boundary curvature: standard deviation";
    CurvMax, "curv_max_per_m", "1/m", "boundary curvature: maximum";
    CurvMin, "curv_min_per_m", "1/m", "boundary curvature: minimum";
    CurvInflections, "curv_inflections", "1", "number of curvature sign changes along the closed boundary (hysteresis +-0.2 1/m)";
    BendingEnergy, "bending_energy_per_m2", "1/m^2", "(1/P) sum kappa^2 ds over the boundary (1/R^2 for a disc of radius R)";
    DistMean, "bdist_mean_m", "m", "distance of boundary points to the region centroid: mean";
    DistMedian, "bdist_median_m", "m", "boundary-to-centroid distance: median";
    DistMax, "bdist_max_m", "m", "boundary-to-centroid distance: max";
    DistMin, "bdist_min_m", "m", "boundary-to-centroid distance: min";
    DistSkewness, "bdist_skewness", "1", "boundary-to-centroid distance: skewness (third standardised moment; 0 if the spread is 0)";
    DistKurtosis, "bdist_kurtosis", "1", "boundary-to-centroid distance: kurtosis m4 / m2^2 (non-excess; 0 if the spread is 0)";
    Thinness, "thinness", "1", "region: 4 pi A / P^2 with A the region area and P perimeter_m";
    AreaPerimeter, "area_perimeter_m", "m", "region: A / P";
    Rectangularity, "rectangularity", "1", "region: A / area of its bounding box aligned with its principal axes";
    Temperature, "temperature", "1", "contour temperature 1 / log2(2P / (P - H)), H the convex-hull perimeter (0 if P <= H)";
    EntropyImage, "entropy_image_bits", "bit", "entropy of the grid's floor / non-floor histogram (cells inside max range)";
    EntropyFront, "entropy_front_bits", "bit", "the same over the front half plane (cell x > 0)";
    Symmetry, "bilateral_symmetry", "1", "region overlapped with its reflection about the major axis through its centroid: overlap / union";
    LandmarkNorm, "landmark_norm_m", "m", "16 landmarks (each sector's dmin point at its centre azimuth): sqrt(sum |S_i|^2) in the robot frame (thesis eq 3.2.9)";
    LandmarkRms, "landmark_rms_size_m", "m", "landmarks centred on their mean S0: sqrt(sum |S_i - S0|^2 / 16)";
    LandmarkMean, "landmark_mean_size_m", "m", "centred landmarks: sum |S_i - S0| / 16";
    LandmarkCentroid, "landmark_centroid_size_m", "m", "centred landmarks: sqrt(sum |S_i - S0|^2) (the translation-invariant 2-norm)";
    Ms1Std, "ms1_std", "1", "grid downscaled 2x2 (0.1 m blocks, mean of the cells inside max range): std of the block values";
    Ms1Entropy, "ms1_entropy_bits", "bit", "grid downscaled 2x2: entropy of the block values (5 levels)";
    Ms2Std, "ms2_std", "1", "grid downscaled 4x4 (0.2 m blocks): std of the block values";
    Ms2Entropy, "ms2_entropy_bits", "bit", "grid downscaled 4x4: entropy of the block values (17 levels)";
    MarkersVisible, "markers_visible", "1", "1 if a red and a green floor marker at the nominal spacing (+- tolerance) were found, else 0 (homing features 0)";
    AlphaG, "alpha_g_rad", "rad", "bearing of the goal (midpoint of the marker pair)";
    BetaG, "beta_g_rad", "rad", "angle from the marker line's perpendicular (pointing away from the robot) to the robot-to-goal line";
    RhoG, "rho_g_m", "m", "distance robot centre to goal";
    AlphaGScaled, "alpha_g_scaled_rad", "rad", "alpha_g_rad * rho_g_m / homing_max_range_m";
    BetaGScaled, "beta_g_scaled_rad", "rad", "beta_g_rad * rho_g_m / homing_max_range_m";
    Pc01, "pc_01", "1", "principal component 1 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 1, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc02, "pc_02", "1", "principal component 2 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 2, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc03, "pc_03", "1", "principal component 3 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 3, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc04, "pc_04", "1", "principal component 4 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 4, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc05, "pc_05", "1", "principal component 5 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 5, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc06, "pc_06", "1", "principal component 6 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 6, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc07, "pc_07", "1", "principal component 7 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 7, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc08, "pc_08", "1", "principal component 8 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 8, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc09, "pc_09", "1", "principal component 9 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 9, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc10, "pc_10", "1", "principal component 10 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 10, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc11, "pc_11", "1", "principal component 11 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 11, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc12, "pc_12", "1", "principal component 12 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 12, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc13, "pc_13", "1", "principal component 13 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 13, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc14, "pc_14", "1", "principal component 14 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 14, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc15, "pc_15", "1", "principal component 15 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 15, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc16, "pc_16", "1", "principal component 16 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 16, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc17, "pc_17", "1", "principal component 17 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 17, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc18, "pc_18", "1", "principal component 18 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 18, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc19, "pc_19", "1", "principal component 19 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 19, mean removed (NaN when the set has no PCA or projects fewer components)";
    Pc20, "pc_20", "1", "principal component 20 of the behavior set's PCA: the projection of the floor mask's block average onto eigen-image 20, mean removed (NaN when the set has no PCA or projects fewer components)";
}

/// The 16 visual-sonar sectors, sector 0 straight ahead, counter-clockwise.
pub const SECTOR_DMIN: [Feature; 16] = [
    Feature::SectorDmin00,
    Feature::SectorDmin01,
    Feature::SectorDmin02,
    Feature::SectorDmin03,
    Feature::SectorDmin04,
    Feature::SectorDmin05,
    Feature::SectorDmin06,
    Feature::SectorDmin07,
    Feature::SectorDmin08,
    Feature::SectorDmin09,
    Feature::SectorDmin10,
    Feature::SectorDmin11,
    Feature::SectorDmin12,
    Feature::SectorDmin13,
    Feature::SectorDmin14,
    Feature::SectorDmin15,
];

/// Front partitions (1/dmin, θmin inputs of thesis Table 7.5), right to left: `(dmin, θmin)`.
pub const PART2: [(Feature, Feature); 2] = [
    (Feature::Part2_0Dmin, Feature::Part2_0Theta),
    (Feature::Part2_1Dmin, Feature::Part2_1Theta),
];
/// Four front partitions of 45°, right to left.
pub const PART4: [(Feature, Feature); 4] = [
    (Feature::Part4_0Dmin, Feature::Part4_0Theta),
    (Feature::Part4_1Dmin, Feature::Part4_1Theta),
    (Feature::Part4_2Dmin, Feature::Part4_2Theta),
    (Feature::Part4_3Dmin, Feature::Part4_3Theta),
];
/// Eight front partitions of 22.5°, right to left.
pub const PART8: [(Feature, Feature); 8] = [
    (Feature::Part8_0Dmin, Feature::Part8_0Theta),
    (Feature::Part8_1Dmin, Feature::Part8_1Theta),
    (Feature::Part8_2Dmin, Feature::Part8_2Theta),
    (Feature::Part8_3Dmin, Feature::Part8_3Theta),
    (Feature::Part8_4Dmin, Feature::Part8_4Theta),
    (Feature::Part8_5Dmin, Feature::Part8_5Theta),
    (Feature::Part8_6Dmin, Feature::Part8_6Theta),
    (Feature::Part8_7Dmin, Feature::Part8_7Theta),
];

/// The principal components of the behavior set's PCA (`pc_01`…`pc_20`), first first:
/// written by the pipeline after the projection, not by the feature extractor.
pub const PC: [Feature; 20] = [
    Feature::Pc01,
    Feature::Pc02,
    Feature::Pc03,
    Feature::Pc04,
    Feature::Pc05,
    Feature::Pc06,
    Feature::Pc07,
    Feature::Pc08,
    Feature::Pc09,
    Feature::Pc10,
    Feature::Pc11,
    Feature::Pc12,
    Feature::Pc13,
    Feature::Pc14,
    Feature::Pc15,
    Feature::Pc16,
    Feature::Pc17,
    Feature::Pc18,
    Feature::Pc19,
    Feature::Pc20,
];

/// Panoramic column heights, columns 1..8 (rear-left to rear-right through ahead).
pub const COL_HEIGHT: [Feature; 8] = [
    Feature::ColHeight1,
    Feature::ColHeight2,
    Feature::ColHeight3,
    Feature::ColHeight4,
    Feature::ColHeight5,
    Feature::ColHeight6,
    Feature::ColHeight7,
    Feature::ColHeight8,
];
/// Panoramic column floor areas, columns 1..8.
pub const COL_FLOOR: [Feature; 8] = [
    Feature::ColFloor1,
    Feature::ColFloor2,
    Feature::ColFloor3,
    Feature::ColFloor4,
    Feature::ColFloor5,
    Feature::ColFloor6,
    Feature::ColFloor7,
    Feature::ColFloor8,
];

/// The whole catalog, in index order.
pub fn catalog() -> &'static [FeatureInfo] {
    &CATALOG
}

/// The catalog without the principal components: the features the extractor computes from
/// the frame itself, which every recording holds.
pub fn visual_features() -> impl Iterator<Item = &'static FeatureInfo> {
    CATALOG.iter().filter(|i| !i.feature.is_component())
}

impl Feature {
    /// Whether this is one of the principal components `pc_01`…`pc_20`.
    pub fn is_component(self) -> bool {
        (Feature::Pc01 as usize..=Feature::Pc20 as usize).contains(&(self as usize))
    }

    /// Every feature, in index order.
    pub fn all() -> &'static [Feature] {
        ALL
    }

    pub fn info(self) -> &'static FeatureInfo {
        &CATALOG[self as usize]
    }

    pub fn name(self) -> &'static str {
        self.info().name
    }

    /// The feature called `name`, if any (linear scan over 152 names: for loading models,
    /// not for the control loop).
    pub fn from_name(name: &str) -> Option<Feature> {
        CATALOG.iter().find(|i| i.name == name).map(|i| i.feature)
    }
}

/// All features of one frame, indexed by [`Feature`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeatureVector(pub [f64; FEATURE_COUNT]);

impl Default for FeatureVector {
    fn default() -> Self {
        Self([0.0; FEATURE_COUNT])
    }
}

impl FeatureVector {
    pub fn get(&self, f: Feature) -> f64 {
        self.0[f as usize]
    }

    pub fn set(&mut self, f: Feature, value: f64) {
        self.0[f as usize] = value;
    }

    pub fn get_by_name(&self, name: &str) -> Option<f64> {
        Feature::from_name(name).map(|f| self.get(f))
    }

    pub fn as_slice(&self) -> &[f64] {
        &self.0
    }
}

/// The catalog as an aligned text table (index, name, unit, definition), one feature a line,
/// for `omnipilot features --list`.
pub fn catalog_table() -> String {
    let name_w = CATALOG.iter().map(|i| i.name.len()).max().unwrap_or(4);
    let unit_w = CATALOG
        .iter()
        .map(|i| i.unit.len())
        .max()
        .unwrap_or(4)
        .max(4);
    let mut s = String::new();
    // Writing into a String cannot fail.
    let _ = writeln!(
        s,
        "{:>3}  {:<name_w$}  {:<unit_w$}  definition",
        "#", "name", "unit"
    );
    for info in &CATALOG {
        let _ = writeln!(
            s,
            "{:>3}  {:<name_w$}  {:<unit_w$}  {}",
            info.index(),
            info.name,
            info.unit,
            info.definition
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn names_are_unique_snake_case_and_indices_follow_order() {
        let mut seen = HashSet::new();
        for (i, info) in catalog().iter().enumerate() {
            assert_eq!(info.index(), i, "{}", info.name);
            assert!(seen.insert(info.name), "duplicate name {}", info.name);
            assert!(
                info.name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
                "{} is not snake_case",
                info.name
            );
            assert!(!info.unit.is_empty() && !info.definition.is_empty());
            assert_eq!(Feature::from_name(info.name), Some(info.feature));
        }
        assert_eq!(FEATURE_COUNT, 152);
        assert_eq!(Feature::from_name("no_such_feature"), None);
    }

    #[test]
    fn vector_lookup_by_feature_and_name_agree() {
        let mut v = FeatureVector::default();
        v.set(Feature::Beta, 0.25);
        v.set(SECTOR_DMIN[3], 1.5);
        assert_eq!(v.get_by_name("beta_rad"), Some(0.25));
        assert_eq!(v.get_by_name("sector_03_dmin_m"), Some(1.5));
        assert_eq!(v.as_slice()[Feature::Beta as usize], 0.25);
    }

    #[test]
    fn table_has_a_header_and_one_line_per_feature() {
        let t = catalog_table();
        assert_eq!(t.lines().count(), FEATURE_COUNT + 1);
        assert!(t.contains("alpha_g_scaled_rad"));
    }
}
